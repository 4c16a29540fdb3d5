"""Policy checkpoints (safetensors + JSON), ONNX export parity in onnxruntime, and the CLI."""

import json

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from fly360 import __version__
from fly360.cli import main
from fly360.errors import Fly360Error
from fly360.policies import OBS_DIM, build, describe, export_onnx, list_policies, load, save
from fly360.policies.export import io_names


def _rollout(model, steps=3, batch=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    state, outs = model.initial_state(batch), []
    with torch.no_grad():
        for _ in range(steps):
            depth = torch.randn(batch, *model.spec.depth_shape, generator=g)
            obs = torch.randn(batch, OBS_DIM, generator=g)
            out, state = model(depth, obs, state)
            outs.append(out)
    return torch.stack(outs)


@pytest.fixture
def ckpt(tmp_path):
    model = build("fly360", height=16, width=32).eval()
    return save(model, tmp_path / "ckpt", preset="smoke", seed=7, note="unit test"), model


def test_round_trip_gives_identical_outputs(ckpt):
    path, model = ckpt
    loaded = load(path)
    assert loaded.name == "fly360" and loaded.overrides == {"height": 16, "width": 32}
    assert torch.equal(_rollout(model), _rollout(loaded))
    cfg = json.loads((path / "config.json").read_text())
    assert cfg["method"] == "fly360" and cfg["preset"] == "smoke" and cfg["seed"] == 7
    assert cfg["package_version"] == __version__ and cfg["meta"] == {"note": "unit test"}
    assert cfg["input_spec"] == {"rig": "erp", "height": 16, "width": 32, "channels": 1, "fov_deg": None}
    assert b"pickle" not in (path / "model.safetensors").read_bytes()[:8]  # plain safetensors header


@pytest.mark.parametrize("name", ["vit-lstm", "cube6"])
def test_round_trip_baselines(tmp_path, name):
    model = build(name, **({"size": 16} if name == "cube6" else {})).eval()
    loaded = load(save(model, tmp_path / name))
    assert torch.equal(_rollout(model), _rollout(loaded))


def _edit_config(path, **changes):
    cfg = json.loads((path / "config.json").read_text())
    cfg.update(changes)
    (path / "config.json").write_text(json.dumps(cfg))


def test_wrong_method_name_is_refused(ckpt):
    path, _ = ckpt
    _edit_config(path, method="fly999")
    with pytest.raises(Fly360Error, match=r"config.json.*unknown policy 'fly999'"):
        load(path)


def test_shape_mismatch_is_refused(ckpt):
    path, _ = ckpt
    _edit_config(path, overrides={"height": 16, "width": 32, "hidden": 128}, parameters=None)
    with pytest.raises(Fly360Error, match=r"tensor '.*' is torch.float32 \(.*\), network 'fly360' needs"):
        load(path)


def test_foreign_weights_are_refused(ckpt, tmp_path):
    path, _ = ckpt
    other = save(build("zhang2025-cnn"), tmp_path / "other")
    (path / "model.safetensors").write_bytes((other / "model.safetensors").read_bytes())
    with pytest.raises(Fly360Error, match="tensors do not match network 'fly360'.*missing: encoder"):
        load(path)


def test_input_spec_mismatch_is_refused(ckpt):
    path, _ = ckpt
    _edit_config(path, input_spec={"rig": "erp", "height": 64, "width": 128, "channels": 1, "fov_deg": None})
    with pytest.raises(Fly360Error, match="input_spec"):
        load(path)


def test_truncated_weights_are_refused(ckpt):
    path, _ = ckpt
    data = (path / "model.safetensors").read_bytes()
    (path / "model.safetensors").write_bytes(data[: len(data) // 2])
    with pytest.raises(Fly360Error, match="corrupt or truncated"):
        load(path)


def test_nan_weights_are_refused(ckpt):
    path, _ = ckpt
    tensors = load_file(str(path / "model.safetensors"))
    tensors["head.bias"][0] = float("nan")
    save_file(tensors, str(path / "model.safetensors"))
    with pytest.raises(Fly360Error, match="'head.bias' holds NaN"):
        load(path)


def test_missing_files_and_bad_json_are_refused(ckpt, tmp_path):
    path, _ = ckpt
    with pytest.raises(Fly360Error, match="not a directory"):
        load(tmp_path / "nowhere")
    (path / "model.safetensors").unlink()
    with pytest.raises(Fly360Error, match="missing model.safetensors"):
        load(path)
    (path / "config.json").write_text('{"format": "fly360-policy", ')
    with pytest.raises(Fly360Error, match="invalid JSON"):
        load(path)
    (path / "config.json").write_text('{"weights": 1}')
    with pytest.raises(Fly360Error, match="not a fly360-policy config"):
        load(path)
    (path / "config.json").unlink()
    with pytest.raises(Fly360Error, match="missing config.json"):
        load(path)


def test_unserialisable_meta_is_refused(tmp_path):
    with pytest.raises(Fly360Error, match="plain JSON"):
        save(build("zhang2025-cnn"), tmp_path / "x", note=object())


def _onnx_parity(model, path, steps=5, batch=2):
    import onnxruntime as ort

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    inputs, outputs = io_names(model)
    assert [i.name for i in sess.get_inputs()] == inputs and [o.name for o in sess.get_outputs()] == outputs
    g = torch.Generator().manual_seed(5)
    state = model.initial_state(batch)
    ort_state = [s.numpy() for s in state]
    worst = 0.0
    for _ in range(steps):
        depth = torch.randn(batch, *model.spec.depth_shape, generator=g)
        obs = torch.randn(batch, OBS_DIM, generator=g)
        with torch.no_grad():
            out, state = model(depth, obs, state)
        res = sess.run(
            None, {"depth": depth.numpy(), "obs": obs.numpy(), **dict(zip(inputs[2:], ort_state, strict=True))}
        )
        ort_state = res[1:]
        for a, b in zip(res, (out, *state), strict=True):
            worst = max(worst, float(np.abs(a - b.numpy()).max()))
    return worst


@pytest.mark.parametrize(
    ("name", "overrides"),
    [("fly360", {}), ("fly360", {"pool": 4, "hidden": 64, "motion_lag": 2}), ("vit-lstm", {}),
     ("zhang2025-cnn", {}), ("vit-fc", {})],
)  # fmt: skip
def test_onnx_matches_torch_over_a_recurrent_sequence(tmp_path, name, overrides):
    torch.manual_seed(0)
    model = build(name, **overrides).eval()
    head = model.head if hasattr(model, "head") else model.out
    with torch.no_grad():  # undo the 0.01 init scale so the action is not tiny next to the tolerance
        head.weight.mul_(100)
    path = export_onnx(model, tmp_path / f"{name}.onnx", batch_size=1)
    assert not model.training  # export must not leave the policy in train mode (LSTM dropout)
    assert _onnx_parity(model, path, batch=3) < 1e-4  # exported at batch 1, run at batch 3 (dynamic batch)


def test_cli_policies_json(capsys):
    assert main(["policies", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in rows] == list_policies()
    for row in rows:
        model = build(row["name"])
        assert row["parameters"] == model.num_parameters() and row["input"]["rig"] == model.spec.rig
        assert tuple(row["depth_shape"]) == model.spec.depth_shape
    assert describe("fly360")["input"]["rig"] == "erp"
    assert main(["policies"]) == 0 and "fly360-planar" in capsys.readouterr().out


def test_cli_export(ckpt, tmp_path, capsys):
    path, model = ckpt
    out = tmp_path / "policy.onnx"
    assert main(["export", str(path), "--format", "onnx", "--out", str(out)]) == 0
    assert out.is_file() and "wrote" in capsys.readouterr().out
    assert _onnx_parity(model, out, steps=3) < 1e-4
    (path / "config.json").write_text("{")
    assert main(["export", str(path), "--out", str(tmp_path / "b.onnx")]) == 2
    assert "invalid JSON" in capsys.readouterr().err
    assert main(["export", str(tmp_path), "--out", str(tmp_path / "b.txt")]) == 2
