"""Trainer: config and presets, episodes, rollout/loss plumbing, CLI end to end, resume, two-rank DDP."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import re
import signal
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from fly360.cli import main
from fly360.control import PolicyController, RenderSettings, Situation
from fly360.errors import Fly360Error
from fly360.policies import REGISTRY, load
from fly360.policies.base import OBS_DIM, encode_depth
from fly360.runs.checkpoint import atomic_directory
from fly360.runs.threads import set_threads
from fly360.sim import SimConfig, clearance, reset
from fly360.stopping import StopRequest
from fly360.train.config import PRESETS, TrainConfig, preset
from fly360.train.episodes import GOAL, HOVER, MOVING, FixedThrows, sample_episodes
from fly360.train.losses import LossWeights, causal_moving_average, rollout_loss
from fly360.train.rollout import batched_clearance, run_rollout
from fly360.train.ship import ship_run
from fly360.train.trainer import Trainer, build_policy, lr_at

set_threads(1)


def tiny(**changes) -> TrainConfig:
    return preset("tiny", "fly360", **changes)


# ----- config -----
@pytest.mark.parametrize("name", PRESETS)
def test_every_preset_builds_every_method(name: str) -> None:
    for method in REGISTRY:
        cfg = preset(name, method)
        assert cfg.method == method and cfg.preset == name
        assert TrainConfig.from_dict(cfg.to_dict()) == cfg  # JSON round trip


@pytest.mark.parametrize("name", ["quick", "tiny"])
def test_cpu_preset_networks_take_their_rigs_images(name: str) -> None:
    for method in REGISTRY:
        policy = build_policy(preset(name, method))
        out, _ = policy(torch.zeros(2, *policy.spec.depth_shape), torch.zeros(2, OBS_DIM))
        assert out.shape[0] == 2 and torch.isfinite(out).all(), method


def test_quick_multiview_inputs_match_fly360_angular_resolution() -> None:
    """The quick preset pools every panoramic rig to about fly360's 11.25 degrees per network pixel."""

    def degrees_per_pixel(method: str) -> float:
        policy = build_policy(preset("quick", method))
        spec, pool = policy.spec, policy.pool.kernel_size
        fov = 360.0 if spec.rig == "erp" else spec.fov_deg
        return fov / (spec.width // pool)

    erp = degrees_per_pixel("fly360")
    assert erp == pytest.approx(11.25)
    for method in ("cube6", "fisheye4"):
        assert degrees_per_pixel(method) == pytest.approx(erp, rel=0.2), method


def test_paper_preset_is_the_papers() -> None:
    cfg = preset("paper")
    assert (cfg.rollout_steps, cfg.lr, cfg.lr_final_ratio, cfg.margin) == (600, 1e-3, 0.01, (0.1, 0.3))
    assert 5000 <= cfg.iterations <= 10000 and cfg.policy_overrides == {}
    assert build_policy(cfg).spec.depth_shape == (1, 64, 128)
    assert cfg.loss == LossWeights()


def test_a_run_saved_with_the_retired_options_off_loads_as_the_current_config() -> None:
    """A config.json written before the options that lost their experiments were removed still loads when they
    were off (the run then trained as today's code does), and equals the config it would be saved as now."""
    cfg = preset("quick")
    old = json.loads(cfg.to_json())
    old.update(init_seed=None, lr_warmup=0, depth_noise_bank=False, launch_miss=[0.0, 0.0], launch_straight_share=0.0)
    old["loss"].update(path=0.0, path_horizon=2.0, pull=0.0, hover_tracking=1.0)
    loaded = TrainConfig.from_dict(old)
    assert loaded == cfg and loaded.to_dict() == cfg.to_dict()
    assert "init_seed" in old and "path" in old["loss"]  # the caller's dict is left as it was
    assert cfg.val_launch_distance == 8.0  # validation throws from the benchmark's distance, always
    for bad in (-1.0, None):
        with pytest.raises(Fly360Error, match="val_launch_distance"):
            tiny(val_launch_distance=bad)


@pytest.mark.parametrize(
    ("option", "value", "loss"),
    [("init_seed", 1, False), ("lr_warmup", 50, False), ("depth_noise_bank", True, False),
     ("launch_miss", [0.0, 0.5], False), ("launch_straight_share", 0.4, False),
     ("pull", 1.0, True), ("path", 1.5, True), ("hover_tracking", 0.5, True)],
)  # fmt: skip
def test_a_run_saved_with_a_retired_option_on_is_refused_by_name(option: str, value, loss: bool) -> None:
    old = json.loads(preset("quick").to_json())
    (old["loss"] if loss else old)[option] = value
    what = "loss weight" if loss else "training option"
    with pytest.raises(Fly360Error, match=re.escape(f"uses {what} {option} = {value!r}, which fly360 no longer has")):
        TrainConfig.from_dict(old)
    refusal = rf"unknown loss weight\(s\) {option};" if loss else rf"bad training option: .*'{option}'; options:"
    with pytest.raises(Fly360Error, match=refusal):  # nor can a new run set it
        tiny(**({"loss": {option: value}} if loss else {option: value}))


def test_a_run_saved_with_the_retired_options_off_resumes_and_one_with_them_on_is_refused(tmp_path: Path) -> None:
    cfg = tiny(iterations=2, val_every=0)
    Trainer(cfg, tmp_path / "run").run(until=1, progress=False)
    path = tmp_path / "run" / "config.json"
    saved = json.loads(path.read_text())
    path.write_text(json.dumps({**saved, "init_seed": None, "launch_miss": [0.0, 0.0]}))
    assert Trainer(cfg, tmp_path / "run", resume=True).iteration == 1
    assert "init_seed" not in json.loads(path.read_text())  # written again as today's config
    path.write_text(json.dumps({**saved, "loss": {**saved["loss"], "pull": 1.0}}))
    with pytest.raises(Fly360Error, match="uses loss weight pull = 1.0, which fly360 no longer has"):
        Trainer(cfg, tmp_path / "run", resume=True)


def test_bad_config_is_refused_with_a_hint() -> None:
    with pytest.raises(Fly360Error, match="--method"):
        preset("quick", "no-such-net")
    with pytest.raises(Fly360Error, match="--preset"):
        preset("huge")
    with pytest.raises(Fly360Error, match="--yaw"):
        tiny(yaw="sideways")
    with pytest.raises(Fly360Error, match="batch_size"):
        tiny(batch_size=0)
    with pytest.raises(Fly360Error, match="margin"):
        tiny(margin=(0.3, 0.1))
    with pytest.raises(Fly360Error, match="options"):
        tiny(no_such_option=1)
    with pytest.raises(Fly360Error, match="renders the 'erp' rig"):
        build_policy(tiny(rig="cube"))
    with pytest.raises(Fly360Error, match="launch_elevation"):
        tiny(launch_elevation=(10.0, 95.0))
    with pytest.raises(Fly360Error, match="ema_decay"):
        tiny(ema_decay=1.0)
    with pytest.raises(Fly360Error, match="grad_decay"):
        tiny(grad_decay=0.0)
    with pytest.raises(Fly360Error, match="tracking_form 'lineage' needs the whole rollout"):
        tiny(tbptt_window=4, loss={"tracking_form": "lineage"})
    with pytest.raises(Fly360Error, match="rollout_steps and val_steps of at least 30"):
        tiny(loss={"tracking_form": "lineage"})  # 12 steps
    with pytest.raises(Fly360Error, match="depth_noise_pooled must be true or false, got 'yes'"):
        tiny(depth_noise_pooled="yes")  # --set depth_noise_pooled=yes (not JSON) arrives as a string


def test_the_gradient_decay_reaches_the_trainers_simulator(tmp_path: Path) -> None:
    assert preset("quick").grad_decay == preset("paper").grad_decay == SimConfig().grad_decay  # the paper's 0.4
    assert Trainer(tiny(grad_decay=0.7), tmp_path / "run").sim.grad_decay == 0.7


@pytest.mark.parametrize("pooled", [False, True])
def test_pooled_depth_noise_reaches_the_network_one_draw_per_pooled_block(tmp_path: Path, pooled: bool) -> None:
    """With ``depth_noise_pooled`` the trainer's controller hands a pool-2 network noise that is constant over
    each 2x2 block (so the pooled input gets N(0, 0.02)); without it, a draw per rendered pixel."""
    cfg = tiny(policy_overrides={"height": 16, "width": 32, "hidden": 32, "pool": 2}, depth_noise_pooled=pooled)
    ctl = Trainer(cfg, tmp_path / "run").controller
    assert ctl.settings.depth_noise == 0.02 and ctl.policy.input_pool == 2
    seen = []
    forward = ctl.policy.forward
    ctl.policy.forward = lambda x, *a: (seen.append(x), forward(x, *a))[1]
    ep = sample_episodes(cfg, np.random.default_rng(5), [21], kinds=[HOVER], max_steps=2)
    ctl.generator = torch.Generator().manual_seed(0)
    situation = Situation(reset(ep.start, SimConfig()), ep.scenes, ep.goal, ep.max_speed, ep.margin)
    ctl.act(situation)
    noise = (seen[0] - encode_depth(ctl.last_depth)).reshape(1, 1, 8, 2, 16, 2)
    constant = bool(torch.allclose(noise, noise[:, :, :, :1, :, :1].expand_as(noise), atol=1e-6))
    assert constant == pooled and 0.01 < float(noise.std()) < 0.03


@pytest.mark.parametrize("pooled", [False, True])
def test_the_controllers_depth_noise_follows_the_generator_it_is_handed(tmp_path: Path, pooled: bool) -> None:
    """The trainer hands the controller a fresh generator every iteration: the noise is drawn from it, so one
    seed gives one noise (resume) and another seed other noise."""
    cfg = tiny(policy_overrides={"height": 16, "width": 32, "hidden": 32, "pool": 2}, depth_noise_pooled=pooled)
    ctl = Trainer(cfg, tmp_path / "run").controller
    ep = sample_episodes(cfg, np.random.default_rng(5), [21], kinds=[HOVER], max_steps=2)
    seen = []
    forward = ctl.policy.forward
    ctl.policy.forward = lambda x, *a: (seen.append(x), forward(x, *a))[1]

    def noise(seed: int) -> torch.Tensor:
        ctl.generator = torch.Generator().manual_seed(seed)
        ctl.reset(1)
        ctl.act(Situation(reset(ep.start, SimConfig()), ep.scenes, ep.goal, ep.max_speed, ep.margin))
        return seen[-1] - encode_depth(ctl.last_depth)

    first = noise(0)
    assert 0.01 < float(first.std()) < 0.03
    assert torch.equal(noise(0), first) and not torch.allclose(noise(1), first)


def test_loss_weights_are_set_one_by_one_over_the_preset() -> None:
    assert preset("paper").loss == LossWeights()  # the paper's objective
    assert preset("quick").loss == LossWeights(tracking_form="lineage")  # with the lineage script's window
    cfg = preset("quick", loss={"jerk": 0.002, "avoid": 2.0})
    assert (cfg.loss.jerk, cfg.loss.avoid, cfg.loss.collide) == (0.002, 2.0, LossWeights().collide)
    assert cfg.loss.tracking_form == "lineage"  # the preset's own choices stay unless named
    assert preset("quick", loss={"tracking_form": "paper"}).loss == LossWeights()
    resumed = cfg.replace(loss={"avoid": 0.5})  # as on --resume
    assert resumed.loss == dataclasses.replace(cfg.loss, avoid=0.5) and resumed.loss.jerk == 0.002
    with pytest.raises(Fly360Error, match="unknown loss weight"):
        preset("quick", loss={"pth": 1.0})


@pytest.mark.parametrize(
    ("change", "message"),
    [({"avoid": -1.0}, "avoid must be a non-negative"), ({"collide": float("nan")}, "collide must be"),
     ({"collide_sharpness": 0.0}, "collide_sharpness must be a positive"), ({"tracking": "1"}, "tracking must be"),
     ({"moving_average_steps": 2.5}, "moving_average_steps must be a positive integer"),
     ({"tracking_form": "future"}, "tracking_form must be one of paper, lineage, got 'future'")],
)  # fmt: skip
def test_bad_loss_weights_are_refused_by_name(change: dict, message: str) -> None:
    with pytest.raises(Fly360Error, match=message):
        preset("quick", loss=change)
    with pytest.raises(Fly360Error, match=message):  # a saved config is checked alike
        TrainConfig.from_dict({**preset("quick").to_dict(), "loss": {**LossWeights().as_dict(), **change}})


def test_cosine_schedule() -> None:
    cfg = tiny(iterations=101, lr=1e-3, lr_final_ratio=0.01)
    lrs = [lr_at(cfg, i) for i in range(101)]
    assert lrs[0] == pytest.approx(1e-3) and lrs[-1] == pytest.approx(1e-5)
    assert lrs[50] == pytest.approx(0.5 * (1e-3 + 1e-5))
    assert all(a >= b for a, b in zip(lrs, lrs[1:], strict=False))


# ----- losses with context (truncated BPTT) -----
def test_loss_context_matches_brute_force() -> None:
    g = torch.Generator().manual_seed(0)
    t, b, c = 40, 3, 7
    v, tgt, acc, vh = (torch.randn(t, b, 3, generator=g) for _ in range(4))
    d, vto, dt = torch.rand(t, b, generator=g) * 2 - 0.5, torch.rand(t, b, generator=g) * 3, torch.full((t, b), 0.07)
    w = LossWeights()
    terms = rollout_loss(velocity=v, target_velocity=tgt, clearance=d, approach_speed=vto, acceleration=acc,
                         velocity_estimate=vh, dt=dt, context=c)  # fmt: skip
    avg = torch.stack([v[max(0, k - 29) : k + 1].mean(0) for k in range(t)])  # brute-force moving average
    err = (avg - tgt)[c:]
    trk = torch.where(err.abs() < 1, 0.5 * err**2, err.abs() - 0.5).sum(-1).mean()
    jerk = torch.stack([((acc[k] - acc[k - 1]) / dt[k, :, None]).square().sum(-1) for k in range(c, t)]).mean()
    vto_c = vto[c:].clamp_min(1.0)
    assert float(terms["tracking"]) == pytest.approx(float(trk), rel=1e-5)
    assert float(terms["jerk"]) == pytest.approx(w.jerk * float(jerk), rel=1e-5)
    assert float(terms["avoid"]) == pytest.approx(
        w.avoid * float((torch.relu(1 - d[c:]) ** 2 * vto_c).mean()), rel=1e-5
    )
    vpred = float((vh - v)[c:].square().sum(-1).mean())
    assert float(terms["velocity_prediction"]) == pytest.approx(w.velocity_prediction * vpred, rel=1e-5)
    assert torch.allclose(causal_moving_average(v, 30), avg, atol=1e-5)
    # without context the first step's jerk is measured from the hover command (zero acceleration)
    whole = rollout_loss(velocity=v, target_velocity=tgt, clearance=d, approach_speed=vto, acceleration=acc,
                         velocity_estimate=vh, dt=dt)  # fmt: skip
    prev = torch.cat([torch.zeros(1, b, 3), acc[:-1]])
    jerk0 = ((acc - prev) / dt[..., None]).square().sum(-1).mean()
    assert float(whole["jerk"]) == pytest.approx(w.jerk * float(jerk0), rel=1e-5)


# ----- episodes -----
def test_episodes_kinds_goals_and_thrown_spheres() -> None:
    cfg = tiny(launch_count=(2, 2), launch_speed=(3.0, 3.0))
    seeds = [11, 12, 13]
    ep = sample_episodes(cfg, np.random.default_rng(0), seeds, kinds=[HOVER, GOAL, MOVING], max_steps=30)
    again = sample_episodes(cfg, np.random.default_rng(0), seeds, kinds=[HOVER, GOAL, MOVING], max_steps=30)
    assert torch.equal(ep.start, again.start) and torch.equal(ep.launcher.directions, again.launcher.directions)
    assert torch.equal(ep.goal[0], ep.start[0]) and not bool(ep.goal_velocity[:2].any())
    dist = float(torch.linalg.norm(ep.goal[1, :2] - ep.start[1, :2]))
    assert cfg.goal_distance[0] - 1e-4 <= dist <= cfg.goal_distance[1] + 1e-4
    assert cfg.goal_speed[0] - 1e-4 <= float(torch.linalg.norm(ep.goal_velocity[2])) <= cfg.goal_speed[1] + 1e-4
    assert ((ep.margin >= 0.1) & (ep.margin <= 0.3)).all() and ((ep.yaw >= -math.pi) & (ep.yaw < math.pi)).all()
    # all thrown spheres wait far away until their first throw, then fly straight at the drone
    centres = ep.scenes.sphere_center.gather(1, ep.launcher.slots[..., None].expand(-1, -1, 3))
    assert (centres.abs() > 1000).all()
    from fly360.sim import reset

    state = reset(ep.start, SimConfig(randomize=False))
    state = dataclasses.replace(state, t=torch.full((3,), 10.0))
    scenes, launcher = ep.launcher.update(ep.scenes, state.t, state.p, state.v)
    c = scenes.sphere_center.gather(1, ep.launcher.slots[..., None].expand(-1, -1, 3))
    v = scenes.sphere_velocity.gather(1, ep.launcher.slots[..., None].expand(-1, -1, 3))
    to_drone = ep.start[:, None] - c
    rng_dist = torch.linalg.norm(to_drone, dim=-1)
    assert ((rng_dist >= cfg.launch_distance[0] - 1e-4) & (rng_dist <= cfg.launch_distance[1] + 1e-4)).all()
    cos = (to_drone * v).sum(-1) / (rng_dist * torch.linalg.norm(v, dim=-1))
    assert torch.allclose(cos, torch.ones_like(cos), atol=1e-5)
    assert torch.allclose(torch.linalg.norm(v, dim=-1), torch.full_like(cos, 3.0), atol=1e-4)
    assert (launcher.throws == 1).all() and (launcher.next_launch > 10.0).all()


def test_validation_throws_come_from_their_fixed_distance_straight_at_the_drone() -> None:
    from fly360.sim import reset

    seeds = [21, 22, 23, 24]
    cfg = tiny(launch_count=(1, 2), launch_homing=(2.0, 2.0))  # training settings validation does not use
    train = sample_episodes(cfg, np.random.default_rng(5), seeds, kinds=[HOVER] * 4)
    val = sample_episodes(cfg, np.random.default_rng(5), seeds, kinds=[HOVER] * 4, launch=FixedThrows(3, 2.5, 0.3, 8.0))
    assert train.launcher.slots.shape[1] == 2 and val.launcher.slots.shape[1] == 3
    assert bool(val.launcher.active.all()) and torch.all(val.launcher.distance == 8.0)
    assert torch.all(val.launcher.speed == 2.5) and not val.launcher.homing.any() and train.launcher.homing.any()
    state = dataclasses.replace(reset(val.start, SimConfig(randomize=False)), t=torch.full((4,), 10.0))
    scenes, _ = val.launcher.update(val.scenes, state.t, state.p, state.v)
    idx = val.launcher.slots[..., None].expand(-1, -1, 3)
    c, v = scenes.sphere_center.gather(1, idx), scenes.sphere_velocity.gather(1, idx)
    to_drone = val.start[:, None] - c
    assert torch.allclose(torch.linalg.norm(to_drone, dim=-1), torch.full((4, 3), 8.0), atol=1e-4)
    unit = v / torch.linalg.norm(v, dim=-1, keepdim=True)
    passing = torch.linalg.norm(torch.linalg.cross(to_drone, unit, dim=-1), dim=-1)
    assert bool((passing < 1e-4).all())  # aimed dead at the drone, as the benchmark throws
    assert torch.allclose(scenes.sphere_radius.gather(1, val.launcher.slots), torch.full((4, 3), 0.3))


def test_training_throws_come_from_their_elevation_band_and_validation_keeps_the_default() -> None:
    seeds = [41, 42, 43, 44]
    default = sample_episodes(tiny(launch_count=(3, 3)), np.random.default_rng(9), seeds, kinds=[HOVER] * 4)
    z = default.launcher.directions[..., 2]
    assert float(z.min()) < math.sin(math.radians(-5)) and float(z.max()) > math.sin(math.radians(30))
    low = tiny(launch_count=(3, 3), launch_elevation=(-5.0, 10.0))
    ep = sample_episodes(low, np.random.default_rng(9), seeds, kinds=[HOVER] * 4)
    elevation = torch.rad2deg(torch.asin(ep.launcher.directions[..., 2]))
    assert float(elevation.min()) >= -5.0 - 1e-3 and float(elevation.max()) <= 10.0 + 1e-3
    throws = FixedThrows(3, 2.5, 0.3, 8.0)
    val = sample_episodes(low, np.random.default_rng(9), seeds, kinds=[HOVER] * 4, launch=throws)
    val_default = sample_episodes(tiny(), np.random.default_rng(9), seeds, kinds=[HOVER] * 4, launch=throws)
    assert torch.equal(val.launcher.directions, val_default.launcher.directions)


def test_homing_spheres_re_aim_at_a_drone_that_moved_until_their_last_metres() -> None:
    from fly360.sim import reset

    seeds = [31, 32, 33, 34]
    straight = sample_episodes(tiny(launch_count=(2, 2)), np.random.default_rng(7), seeds, kinds=[HOVER] * 4)
    cfg = tiny(launch_count=(2, 2), launch_distance=(6.0, 8.0), launch_homing=(2.0, 2.0))
    ep = sample_episodes(cfg, np.random.default_rng(7), seeds, kinds=[HOVER] * 4)
    assert torch.equal(straight.launcher.directions, ep.launcher.directions)  # homing drawn last
    assert not straight.launcher.homing.any() and bool((ep.launcher.homing == 2.0).all())
    state = reset(ep.start, SimConfig(randomize=False))
    state = dataclasses.replace(state, t=torch.full((4,), 10.0))
    scenes, launcher = ep.launcher.update(ep.scenes, state.t, state.p, state.v)  # every sphere thrown, 6-8 m away
    idx = launcher.slots[..., None].expand(-1, -1, 3)

    def course(scenes, p):
        c, v = scenes.sphere_center.gather(1, idx), scenes.sphere_velocity.gather(1, idx)
        unit = v / torch.linalg.norm(v, dim=-1, keepdim=True)
        return torch.linalg.norm(torch.linalg.cross(p[:, None] - c, unit, dim=-1), dim=-1), v

    moved = dataclasses.replace(state, p=state.p + torch.tensor([0.0, 1.0, 0.0]))  # the drone stepped aside
    passing, _ = course(scenes, moved.p)
    assert bool((passing > 0.3).all())  # the straight course now misses it
    steered, launcher = launcher.update(scenes, moved.t, moved.p, moved.v)
    passing, v = course(steered, moved.p)
    assert bool((passing < 1e-4).all())  # re-aimed dead at it, same speed
    assert torch.allclose(torch.linalg.norm(v, dim=-1), launcher.speed)
    before = steered.sphere_velocity.gather(1, idx)[:, 0]
    ahead = before / torch.linalg.norm(before, dim=-1, keepdim=True) + torch.tensor([0.0, 0.0, 0.3])
    near = dataclasses.replace(moved, p=steered.sphere_center.gather(1, idx)[:, 0] + 1.5 * ahead)  # off its course
    after, _ = launcher.update(steered, near.t, near.p, near.v)
    assert torch.equal(after.sphere_velocity.gather(1, idx)[:, 0], before)  # within 2 m: it flies straight on


def test_batched_clearance_equals_per_step_calls() -> None:
    cfg = tiny()
    ep = sample_episodes(cfg, np.random.default_rng(1), [3, 4], kinds=[HOVER, HOVER], max_steps=10)
    g = torch.Generator().manual_seed(0)
    t = 6
    p = ep.start[None] + torch.cumsum(torch.randn(t + 1, 2, 3, generator=g) * 0.2, 0)
    dt = torch.full((t, 2), 1 / 15)
    scenes, list_scenes = ep.scenes, []
    for k in range(t):
        scenes = scenes.moved(dt[k])
        list_scenes.append(scenes)
    v = torch.randn(t, 2, 3, generator=g)
    d, approach = batched_clearance(p[:-1], p[1:], list_scenes, dt, v)
    for k in range(t):
        ref = clearance(p[k], p[k + 1], list_scenes[k], dt=dt[k])
        assert torch.allclose(d[k], ref.distance, atol=1e-5)
        assert torch.allclose(approach[k], ref.approach_speed(v[k]), atol=1e-5)


# ----- rollout plumbing -----
def _rollout(cfg: TrainConfig, **kw):
    torch.manual_seed(0)
    policy = build_policy(cfg)
    ctl = PolicyController(policy, RenderSettings(depth_noise=0.0))
    ep = sample_episodes(cfg, np.random.default_rng(5), [21, 22], kinds=[HOVER, GOAL], max_steps=cfg.rollout_steps)
    res = run_rollout(ctl, ep, SimConfig(), cfg.rollout_steps, generator=torch.Generator().manual_seed(3), **kw)
    return res, [p.grad.clone() for p in policy.parameters()]


def test_truncated_windows_keep_the_loss_value_and_checkpointing_keeps_gradients() -> None:
    cfg = tiny(rollout_steps=14)
    full, g_full = _rollout(cfg)
    windows, g_win = _rollout(cfg, tbptt_window=5)
    for k, v in full.terms.items():
        assert windows.terms[k] == pytest.approx(v, rel=1e-5, abs=1e-9), k
    assert any(not torch.allclose(a, b) for a, b in zip(g_full, g_win, strict=True))  # truncated: not the same
    cfg_ck = tiny(rollout_steps=14, grad_checkpoint=True)
    torch.manual_seed(0)
    policy = build_policy(cfg_ck)
    ctl = PolicyController(policy, RenderSettings(depth_noise=0.0))
    ctl.checkpoint = True
    ep = sample_episodes(cfg, np.random.default_rng(5), [21, 22], kinds=[HOVER, GOAL], max_steps=14)
    ck = run_rollout(ctl, ep, SimConfig(), 14, generator=torch.Generator().manual_seed(3))
    assert ck.terms["total"] == pytest.approx(full.terms["total"], rel=1e-6)
    for a, p in zip(g_full, policy.parameters(), strict=True):
        assert torch.allclose(a, p.grad, rtol=1e-4, atol=1e-7)


def test_the_lineage_tracking_form_changes_only_the_tracking_term_of_the_rollout() -> None:
    cfg = tiny(rollout_steps=36)  # at least the 30-step window
    paper, g_paper = _rollout(cfg)
    lineage, g_lineage = _rollout(cfg, weights=LossWeights(tracking_form="lineage"))
    assert lineage.terms["tracking"] > 0 and lineage.terms["tracking"] != pytest.approx(paper.terms["tracking"])
    for k in ("avoid", "collide", "velocity_prediction"):
        assert lineage.terms[k] == pytest.approx(paper.terms[k], rel=1e-6)  # the same rollout
    assert all(torch.isfinite(g).all() for g in g_lineage)
    assert any(not torch.allclose(a, b) for a, b in zip(g_lineage, g_paper, strict=True))


@pytest.mark.parametrize("yaw", ["fixed-random", "free"])
def test_yaw_strategies(yaw: str) -> None:
    cfg = tiny(yaw=yaw, rollout_steps=15)
    policy = build_policy(cfg)
    ep = sample_episodes(cfg, np.random.default_rng(2), [31, 32], kinds=[GOAL, GOAL], max_steps=15)
    sim = SimConfig(yaw_mode=cfg.yaw_mode)
    res = run_rollout(PolicyController(policy), ep, sim, 15, generator=torch.Generator().manual_seed(0), grad=False)
    to_goal = ep.goal - res.final_state.p
    want = torch.atan2(to_goal[:, 1], to_goal[:, 0])
    err0 = torch.remainder(ep.yaw - want + math.pi, 2 * math.pi) - math.pi
    err1 = torch.remainder(res.final_state.yaw - want + math.pi, 2 * math.pi) - math.pi
    if yaw == "fixed-random":
        assert torch.equal(res.final_state.yaw, ep.yaw)  # held all episode
    else:  # 1 s of a 4/s first-order turn toward the goal: under 5% of the initial error left
        assert (err1.abs() <= 0.05 * err0.abs() + 0.02).all(), (err0, err1)


@pytest.mark.parametrize("method", ["cube6", "fisheye4", "zhang2025-cnn"])
def test_other_rigs_train_with_the_same_trainer(method: str, tmp_path: Path) -> None:
    trainer = Trainer(preset("tiny", method, iterations=1, val_every=0, yaw="free"), tmp_path / method)
    before = [p.detach().clone() for p in trainer.policy.parameters()]
    row = trainer.train_iteration()
    assert math.isfinite(row["total"]) and row["grad_norm"] > 0
    assert trainer.controller.last_depth.shape[1:] == trainer.policy.spec.depth_shape
    assert any(not torch.equal(a, b) for a, b in zip(before, trainer.policy.parameters(), strict=True))


# ----- CLI, resume, DDP -----
def _rows(run: Path) -> list[dict[str, str]]:
    with (run / "log.csv").open() as f:
        return [r for r in csv.DictReader(f) if r["total"]]


def test_tiny_preset_runs_end_to_end_through_the_cli(tmp_path: Path, capsys) -> None:
    run = tmp_path / "run"
    assert main(["train", "--preset", "tiny", "--out", str(run), "--no-progress"]) == 0
    rows = _rows(run)
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3]
    assert all(math.isfinite(float(r["total"])) and float(r["total"]) > 0 for r in rows)
    assert (run / "loss.png").stat().st_size > 1000
    policy = load(run / "checkpoint" / "policy")
    assert policy.name == "fly360" and policy.spec.height == 16
    assert main(["plot", str(run)]) == 0
    assert "validation success" in capsys.readouterr().out
    # the same --out again without --resume is refused, and so is resuming with other options
    assert main(["train", "--preset", "tiny", "--out", str(run), "--no-progress"]) == 2
    assert main(["train", "--preset", "tiny", "--out", str(run), "--resume", "--set", "batch_size=3"]) == 2
    assert main(["train", "--preset", "tiny", "--out", str(tmp_path / "new"), "--resume"]) == 2
    assert main(["train", "--preset", "tiny", "--out", str(tmp_path / "x"), "--set", "nope=1"]) == 2
    err = capsys.readouterr().err
    assert "already holds a run" in err and "batch_size" in err and "no checkpoint" in err and "nope" in err
    # shipping: the policy directory plus provenance; a run stopped early is refused unless asked
    assert main(["ship", str(run), "--out", str(tmp_path / "weights" / "fly360")]) == 0
    shipped = tmp_path / "weights" / "fly360"
    info = json.loads((shipped / "training.json").read_text())
    assert (info["method"], info["preset"], info["iterations"], info["yaw"]) == ("fly360", "tiny", 3, "fixed-random")
    assert set(info["validation"]) >= {"val_success", "val_success_hover"}
    assert torch.equal(load(shipped).state_dict()["head.weight"], policy.state_dict()["head.weight"])
    short = tmp_path / "short"
    assert main(["train", "--preset", "tiny", "--out", str(short), "--no-progress", "--stop-at", "1"]) == 0
    assert main(["ship", str(short), "--out", str(tmp_path / "w2")]) == 2
    assert "stopped at iteration 1 of 3" in capsys.readouterr().err
    # several runs' validation curves in one picture
    assert main(["plot", str(run), str(short), "--compare", str(tmp_path / "cmp.png")]) == 0
    assert (tmp_path / "cmp.png").stat().st_size > 1000
    assert main(["plot", str(run), str(short)]) == 2
    assert "--compare" in capsys.readouterr().err


def test_resume_after_a_signal_reproduces_the_uninterrupted_run(
    tmp_path: Path, monkeypatch, signal_after_iteration
) -> None:
    cfg = tiny(iterations=4, val_every=0)
    a = Trainer(cfg, tmp_path / "a")
    rows_a = a.run(progress=False)
    signal_after_iteration(Trainer, 2)
    b = Trainer(cfg, tmp_path / "b")
    with StopRequest() as stop:
        stopped = b.run(progress=False, stop=stop)
    assert (len(stopped), b.stopped_by) == (2, "SIGTERM")  # it finished iteration 2, checkpointed, returned
    monkeypatch.undo()
    del b
    b = Trainer(cfg, tmp_path / "b", resume=True)
    assert b.iteration == 2
    rows_b = b.run(progress=False)
    keys = ("total", "tracking", "avoid", "collide", "grad_norm", "lr")
    assert [[r[k] for k in keys] for r in rows_a[2:]] == [[r[k] for k in keys] for r in rows_b]
    for pa, pb in zip(a.policy.parameters(), b.policy.parameters(), strict=True):
        assert torch.equal(pa, pb)
    assert [r["total"] for r in _rows(tmp_path / "a")] == [r["total"] for r in _rows(tmp_path / "b")]


def test_train_command_stopped_by_sigterm_says_how_to_go_on(
    tmp_path: Path, monkeypatch, capsys, signal_after_iteration
) -> None:
    run, handler = tmp_path / "run", signal.getsignal(signal.SIGTERM)
    signal_after_iteration(Trainer, 1)
    assert main(["train", "--preset", "tiny", "--out", str(run), "--no-progress"]) == 128 + signal.SIGTERM
    out = capsys.readouterr().out
    assert "iteration 1/3" in out and "stopped by SIGTERM" in out and "--resume" in out
    assert signal.getsignal(signal.SIGTERM) is handler  # the command put the handler back
    monkeypatch.undo()
    assert main(["train", "--preset", "tiny", "--out", str(run), "--no-progress", "--resume"]) == 0
    assert [int(r["iteration"]) for r in _rows(run)] == [1, 2, 3]


def test_train_command_signal_in_the_final_iteration_completes_the_run(
    tmp_path: Path, capsys, signal_after_iteration
) -> None:
    signal_after_iteration(Trainer, 3)  # the tiny preset's last iteration
    assert main(["train", "--preset", "tiny", "--out", str(tmp_path / "run"), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "iteration 3/3" in out and "stopped by" not in out


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_tiny_preset_trains_validates_and_resumes_on_cuda(tmp_path: Path) -> None:
    """The paper preset's GPU path (torch ray caster, device generators, checkpointed activations) on the tiny
    network. Resumed iterations match the uninterrupted run's to a tolerance, not bitwise: CUDA's backward
    kernels may sum in another order from call to call."""
    cfg = tiny(device="cuda", render_backend="torch", grad_checkpoint=True, iterations=4, val_every=2)
    a = Trainer(cfg, tmp_path / "a")
    rows_a = a.run(progress=False)
    assert all(p.is_cuda for p in a.policy.parameters())
    assert all(math.isfinite(r["total"]) and r["grad_norm"] > 0 for r in rows_a)
    assert "val_success" in rows_a[1] and 0.0 <= rows_a[1]["val_success"] <= 1.0
    b = Trainer(cfg, tmp_path / "b")
    b.run(until=2, progress=False)
    b = Trainer(cfg, tmp_path / "b", resume=True)
    rows_b = b.run(progress=False)
    for ra, rb in zip(rows_a[2:], rows_b, strict=True):
        assert math.isclose(ra["total"], rb["total"], rel_tol=1e-3), (ra["total"], rb["total"])
    for pa, pb in zip(a.policy.parameters(), b.policy.parameters(), strict=True):
        assert torch.allclose(pa, pb, rtol=1e-3, atol=1e-5)


def test_init_from_starts_from_a_shipped_policy_and_refuses_another_network(tmp_path: Path) -> None:
    first = Trainer(tiny(iterations=2, val_every=0, seed=1), tmp_path / "first")
    first.run(progress=False)
    ship_run(tmp_path / "first", tmp_path / "weights")
    tuned = Trainer(tiny(iterations=2, val_every=0, seed=2, init_from=str(tmp_path / "weights")), tmp_path / "tuned")
    fresh = Trainer(tiny(iterations=2, val_every=0, seed=2), tmp_path / "fresh")
    for name, p in first.policy.state_dict().items():
        assert torch.equal(tuned.policy.state_dict()[name], p), name
    assert any(not torch.equal(a, b) for a, b in zip(fresh.policy.parameters(), first.policy.parameters(), strict=True))
    other = tiny(init_from=str(tmp_path / "weights"), policy_overrides={"height": 16, "width": 32, "hidden": 16})
    with pytest.raises(Fly360Error, match="init_from .*policy_overrides"):
        Trainer(other, tmp_path / "other")
    with pytest.raises(Fly360Error, match="not a directory"):
        Trainer(tiny(init_from=str(tmp_path / "nowhere")), tmp_path / "nowhere-run")


def test_weight_average_is_the_moving_average_resumes_exactly_and_is_what_ships(tmp_path: Path) -> None:
    decay = 0.6
    cfg = tiny(iterations=4, val_every=0, ema_decay=decay)
    a = Trainer(cfg, tmp_path / "a")
    expected: list[torch.Tensor] | None = None
    for k in range(1, 5):
        a.run(until=k, progress=False)
        now = [p.detach().clone() for p in a.policy.parameters()]
        if expected is not None:
            now = [decay * e + (1 - decay) * p for e, p in zip(expected, now, strict=True)]
        expected = now
    assert expected is not None
    average = list(a.ema.module.parameters())
    for e, m in zip(expected, average, strict=True):
        torch.testing.assert_close(m, e)
    last = list(a.policy.parameters())
    assert any(not torch.equal(m, p) for m, p in zip(average, last, strict=True))  # not the last weights
    # resumed halfway, the average comes out the same as the uninterrupted run's
    b = Trainer(cfg, tmp_path / "b")
    b.run(until=2, progress=False)
    b = Trainer(cfg, tmp_path / "b", resume=True)
    b.run(progress=False)
    for m, n in zip(average, b.ema.module.parameters(), strict=True):
        assert torch.equal(m, n)
    # a run keeps the average beside the last weights; shipping takes the average unless told otherwise
    assert main(["ship", str(tmp_path / "a"), "--out", str(tmp_path / "w-ema")]) == 0
    assert main(["ship", str(tmp_path / "a"), "--out", str(tmp_path / "w-last"), "--weights", "last"]) == 0
    name, first = next(iter(a.policy.state_dict().items()))
    assert torch.equal(load(tmp_path / "w-ema").state_dict()[name], a.ema.module.state_dict()[name])
    assert torch.equal(load(tmp_path / "w-last").state_dict()[name], first)
    info = json.loads((tmp_path / "w-ema" / "training.json").read_text())
    assert (info["weights"], info["config"]["ema_decay"]) == ("ema", decay)
    # without an average: "auto" ships the last weights, "ema" says there is none
    plain = tmp_path / "plain"
    Trainer(tiny(iterations=1, val_every=0), plain).run(progress=False)
    assert main(["ship", str(plain), "--out", str(tmp_path / "w-plain")]) == 0
    assert json.loads((tmp_path / "w-plain" / "training.json").read_text())["weights"] == "last"
    with pytest.raises(Fly360Error, match="no moving average"):
        ship_run(plain, tmp_path / "w-none", weights="ema")


def test_atomic_directory_replaces_only_a_complete_write(tmp_path: Path) -> None:
    final = tmp_path / "checkpoint"
    final.mkdir()
    (final / "old.txt").write_text("old")
    (tmp_path / "checkpoint.tmp").mkdir()  # left by a killed writer
    (tmp_path / "checkpoint.tmp" / "junk").write_text("junk")
    with pytest.raises(RuntimeError), atomic_directory(final) as tmp:
        tmp.mkdir()
        (tmp / "new.txt").write_text("half")
        raise RuntimeError("killed while writing")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint"]
    assert [p.name for p in final.iterdir()] == ["old.txt"]
    with atomic_directory(final) as tmp:
        tmp.mkdir()
        (tmp / "new.txt").write_text("new")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint"]
    assert [p.name for p in final.iterdir()] == ["new.txt"]


def _ddp_worker(rank: int, store: str, out: str) -> None:
    import torch.distributed as dist

    set_threads(1)
    dist.init_process_group("gloo", init_method=f"file://{store}", rank=rank, world_size=2)
    try:
        cfg = tiny(iterations=3, val_every=0)
        trainer = Trainer(cfg, Path(out) / "run")
        init = [p.detach().clone() for p in trainer.policy.parameters()]
        if rank == 1:  # a signal that reaches one rank only: both must stop after the same iteration
            step = trainer.train_iteration

            def step_then_signal() -> dict:
                row = step()
                if trainer.iteration == 2:
                    signal.raise_signal(signal.SIGTERM)
                return row

            trainer.train_iteration = step_then_signal
        with StopRequest() as stop:
            rows = trainer.run(progress=False, stop=stop)
        params = torch.cat([p.detach().reshape(-1) for p in trainer.policy.parameters()])
        moved = float(sum((p.detach() - q).abs().sum() for p, q in zip(trainer.policy.parameters(), init, strict=True)))
        save_file({"params": params.contiguous()}, str(Path(out) / f"rank{rank}.safetensors"))
        info = {"moved": moved, "local": trainer.local_loss, "total": rows[-1]["total"],
                "iteration": trainer.iteration, "stopped_by": trainer.stopped_by}  # fmt: skip
        (Path(out) / f"rank{rank}.json").write_text(json.dumps(info))
    finally:
        dist.destroy_process_group()


@pytest.mark.slow  # two fresh processes import torch and numba (~1 min on 2 busy cores)
@pytest.mark.skipif(sys.platform == "win32", reason="gloo file store")
def test_two_rank_data_parallel_keeps_parameters_identical(tmp_path: Path) -> None:
    import torch.multiprocessing as mp

    mp.spawn(_ddp_worker, args=(str(tmp_path / "store"), str(tmp_path)), nprocs=2, join=True)
    p0, p1 = (load_file(str(tmp_path / f"rank{k}.safetensors"))["params"] for k in (0, 1))
    r0, r1 = (json.loads((tmp_path / f"rank{k}.json").read_text()) for k in (0, 1))
    assert torch.equal(p0, p1)  # the same update on both ranks
    assert (r0["iteration"], r0["stopped_by"], r1["iteration"], r1["stopped_by"]) == (
        2, "another rank's signal", 2, "SIGTERM"
    )  # fmt: skip
    saved = json.loads((tmp_path / "run" / "checkpoint" / "trainer.json").read_text())
    assert saved["iteration"] == 2
    assert r0["moved"] > 0 and r1["moved"] > 0  # ... which did move the parameters
    assert r0["local"] != r1["local"]  # each rank simulated its own batch
    assert r0["total"] == pytest.approx(0.5 * (r0["local"] + r1["local"]))  # the logged loss is the mean
