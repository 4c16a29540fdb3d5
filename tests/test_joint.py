"""fly360-joint: RGB input through the controller, end-to-end training (gradients into the depth network),
checkpoints, depth initialisation from a panodepth checkpoint, and the registry listing."""

import json

import pytest
import torch

from fly360.cli import main
from fly360.control import PolicyController, Situation
from fly360.errors import Fly360Error
from fly360.perception.panodepth import PanoDepthConfig, PanoDepthNet, save_network
from fly360.policies import OBS_DIM, build, load, save
from fly360.policies.joint import JointPolicy
from fly360.render import render
from fly360.sim import SimConfig, camera_pose, reset
from fly360.train.config import preset
from fly360.train.trainer import Trainer

TINY = {"height": 16, "width": 32, "hidden": 32, "depth_channels": [8, 12, 16]}


def _joint(seed=0, **kw):
    torch.manual_seed(seed)
    return build("fly360-joint", **{**TINY, **kw})


def _inputs(batch=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(batch, 3, 16, 32, generator=g), torch.randn(batch, OBS_DIM, generator=g)


def test_declares_rgb_input_and_refuses_depth():
    model = _joint()
    assert isinstance(model, JointPolicy)
    assert model.spec.modality == "rgb" and model.spec.depth_shape == (3, 16, 32)
    assert model.spec.to_dict()["modality"] == "rgb"
    with pytest.raises(Fly360Error, match=r"RGB must be \(B, 3, 16, 32\)"):
        model(torch.rand(2, 1, 16, 32), torch.zeros(2, OBS_DIM))


def test_the_policy_sees_the_depth_networks_metric_output():
    model = _joint(1).eval()
    rgb, obs = _inputs()
    with torch.no_grad():
        out, (h,) = model(rgb, obs)
        from fly360.policies import encode_depth

        x = encode_depth(model.depth_net(rgb)[:, None])
        want, (h2,) = model.policy(x, obs)  # the two stages by hand
    assert torch.allclose(out, want) and torch.allclose(h, h2)


def test_controller_renders_rgb_for_an_rgb_policy():
    from fly360.scene.generators import generate
    from fly360.scene.primitives import SceneBatch

    model = _joint(2).eval()
    controller = PolicyController(model)
    scenes = SceneBatch.from_scenes([generate("train", 3, 0.5, spawn_count=1)] * 2)
    start = torch.tensor(generate("train", 3, 0.5, spawn_count=1).spawn_points[0]).float()
    state = reset(start.expand(2, 3).clone(), SimConfig())
    sit = Situation(state, scenes, start.expand(2, 3), torch.full((2,), 2.0), torch.full((2,), 0.2))
    rgb = controller.perceive(sit)
    pos, rot = camera_pose(state)
    ref = render(scenes, model.spec.make_rig(), pos, rot, 30.0, rgb=True)
    assert rgb.shape == (2, 3, 16, 32) and torch.equal(rgb, ref.rgb[:, 0].permute(0, 3, 1, 2))
    assert torch.equal(controller.last_depth, ref.depth)  # the rendered depth stays available for logs
    with torch.no_grad():
        u, v_hat = controller.act(sit)
        controller.reset(2)
        u2, _ = controller.act(sit, rgb)  # an externally supplied image gives the same decision
    assert u.shape == v_hat.shape == (2, 3) and torch.allclose(u, u2)


def test_tiny_preset_trains_end_to_end_and_gradients_reach_the_depth_network(tmp_path):
    cfg = preset("tiny", "fly360-joint", iterations=1, val_every=0)
    trainer = Trainer(cfg, tmp_path / "run")
    before = {k: v.clone() for k, v in trainer.policy.depth_net.state_dict().items()}
    trainer.run(progress=False)
    assert trainer.controller.last_depth.shape == (cfg.batch_size, 1, 16, 32)
    for name, p in trainer.policy.depth_net.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0, name
    moved = [k for k, v in trainer.policy.depth_net.state_dict().items() if not torch.equal(v, before[k])]
    assert moved  # the optimiser stepped the depth network too
    trained = load(tmp_path / "run" / "checkpoint" / "policy")
    rgb, obs = _inputs()
    with torch.no_grad():
        assert torch.allclose(trained(rgb, obs)[0], trainer.policy.eval()(rgb, obs)[0])


def test_recomputation_gives_the_same_gradients():
    grads = []
    for recompute in (1, 0):
        model = _joint(4, recompute=recompute).train()
        rgb, obs = _inputs(seed=4)
        out, state = model(rgb, obs)
        out2, _ = model(rgb.flip(-1), obs, state)
        (out.square().sum() + out2.square().sum()).backward()
        grads.append(torch.cat([p.grad.flatten() for p in model.depth_net.parameters()]))
    assert grads[0].abs().sum() > 0 and torch.allclose(grads[0], grads[1], rtol=1e-4, atol=1e-9)


def test_checkpoint_round_trip_and_old_depth_checkpoints_still_load(tmp_path):
    model = _joint(5).eval()
    save(model, tmp_path / "joint")
    spec = json.loads((tmp_path / "joint" / "config.json").read_text())["input_spec"]
    assert spec["modality"] == "rgb" and spec["channels"] == 3
    loaded = load(tmp_path / "joint")
    rgb, obs = _inputs(seed=5)
    with torch.no_grad():
        assert torch.equal(loaded(rgb, obs)[0], model(rgb, obs)[0])
    save(build("fly360", height=16, width=32), tmp_path / "depth")  # written as before the field existed
    cfg = json.loads((tmp_path / "depth" / "config.json").read_text())
    assert "modality" not in cfg["input_spec"]
    assert load(tmp_path / "depth").spec.modality == "depth"


def test_depth_part_can_start_from_a_panodepth_checkpoint(tmp_path):
    torch.manual_seed(6)
    net = PanoDepthNet(PanoDepthConfig(height=16, width=32, channels=(8, 12, 16)))
    save_network(net, tmp_path / "pd")
    model = _joint(7, depth_init=str(tmp_path / "pd"))
    for (k, a), b in zip(net.state_dict().items(), model.depth_net.state_dict().values(), strict=True):
        assert torch.equal(a, b), k
    with pytest.raises(Fly360Error, match="depth_init .* holds a panodepth network"):
        _joint(depth_channels=[8, 8, 8], depth_init=str(tmp_path / "pd"))
    with pytest.raises(Fly360Error, match="not a directory"):
        _joint(depth_init=str(tmp_path / "missing"))


def test_listed_by_fly360_policies(capsys):
    assert main(["policies"]) == 0
    line = [r for r in capsys.readouterr().out.splitlines() if r.startswith("fly360-joint")]
    assert line and "3x64x128" in line[0]
