"""onnxruntime as a policy runtime: ``fly360 export --check``, :func:`check_onnx`, :class:`OnnxPolicy` behind
``Decision``, and ``fly360 fly --runtime`` selection (``load_policy``)."""

import re
import sys
import time

import numpy as np
import pytest
import torch

pytest.importorskip("onnxruntime")
pytest.importorskip("onnx")

from fly360.cli import build_parser, main  # noqa: E402
from fly360.deploy.cli import faster, load_policy, onnx_policy  # noqa: E402
from fly360.deploy.mavlink import Telemetry  # noqa: E402
from fly360.deploy.runtime import Decision  # noqa: E402
from fly360.errors import Fly360Error  # noqa: E402
from fly360.policies import build, export_onnx, save  # noqa: E402
from fly360.policies import onnx_runner as onnx_runner_module  # noqa: E402
from fly360.policies.export import CHECK_TOLERANCE, check_onnx, check_sequence  # noqa: E402
from fly360.policies.inference import InferencePolicy  # noqa: E402
from fly360.policies.onnx_runner import OnnxPolicy  # noqa: E402

SMALL = {"height": 16, "width": 32, "hidden": 32}


def _policy(name="fly360", **overrides):
    torch.manual_seed(0)
    model = build(name, **overrides).eval()
    head = model.head if hasattr(model, "head") else model.out
    with torch.no_grad():  # undo the 0.01 init scale: actions of order one, so 1e-4 means something
        head.weight.mul_(100)
    return model


@pytest.fixture
def ckpt(tmp_path):
    return save(_policy(**SMALL), tmp_path / "ckpt")


def test_cli_export_check_prints_the_difference(ckpt, tmp_path, capsys):
    out = tmp_path / "p.onnx"
    assert main(["export", str(ckpt), "--out", str(out), "--check"]) == 0
    text = capsys.readouterr().out
    assert out.is_file() and "wrote" in text
    m = re.search(r"over 16 recurrent steps.*action ([\d.e+-]+).*state ([\d.e+-]+); tolerance 1e-04: ok", text)
    assert m, text
    assert float(m[1]) < CHECK_TOLERANCE and float(m[2]) < CHECK_TOLERANCE


def test_cli_export_check_without_onnxruntime_names_the_extra(ckpt, tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "onnxruntime", None)  # import onnxruntime -> ImportError
    assert main(["export", str(ckpt), "--out", str(tmp_path / "p.onnx"), "--check"]) == 2
    err = capsys.readouterr().err
    assert "pip install 'fly360[onnx]'" in err and len(err.strip().splitlines()) == 1


def test_check_onnx_passes_then_detects_a_wrong_graph(tmp_path):
    model = _policy("vit-lstm")  # two state tensors (h, c)
    path = export_onnx(model, tmp_path / "p.onnx")
    r = check_onnx(model, path, steps=6)
    assert r["steps"] == 6 and set(r["state_diffs"]) == {"h", "c"}
    assert r["action_max_abs_diff"] < CHECK_TOLERANCE and r["state_max_abs_diff"] < CHECK_TOLERANCE
    assert r["action_max_abs"] > 0.01  # the scale the differences are read against
    with torch.no_grad():  # the torch network moves on, the graph keeps the old weights
        for p in model.parameters():
            p.add_(1e-2 * torch.randn_like(p))
    with pytest.raises(Fly360Error, match=r"does not match policy vit-lstm over 6 steps: max \|diff\| action"):
        check_onnx(model, path, steps=6)


def test_check_onnx_fails_on_nan(tmp_path):
    model = _policy(**SMALL)
    path = export_onnx(model, tmp_path / "p.onnx")
    with torch.no_grad():
        model.head.bias.fill_(float("nan"))  # NaN > tolerance is False: must still fail
    with pytest.raises(Fly360Error, match="nan"):
        check_onnx(model, path, steps=2)


@pytest.mark.parametrize(("name", "overrides", "batch"), [("fly360", {**SMALL, "motion_lag": 2}, 1),
                                                         ("zhang2025-cnn", {}, 2)])  # fmt: skip
def test_onnx_runner_equals_torch_over_a_recurrent_sequence(name, overrides, batch):
    model = _policy(name, **overrides)
    runner = OnnxPolicy.from_policy(model, check_steps=0)
    assert runner.state_names == model.state_names and runner.spec == model.spec
    assert runner.input_pool == model.input_pool and runner.num_parameters() == model.num_parameters()
    depth, obs = check_sequence(model, steps=12, batch=batch, seed=3)
    want_s, got_s, scale = model.initial_state(batch), runner.initial_state(batch), 0.0
    with torch.inference_mode():  # as Decision calls it
        for d, o in zip(depth, obs, strict=True):
            want, want_s = model(d, o, want_s)
            got, got_s = runner(d, o, got_s)
            scale = max(scale, float(want.abs().max()))
            torch.testing.assert_close(got, want, atol=1e-4, rtol=0)
            for g, w in zip(got_s, want_s, strict=True):
                torch.testing.assert_close(g, w, atol=1e-4, rtol=0)
    assert scale > 0.1
    with pytest.raises(Fly360Error, match="depth must be"):  # the torch policy's input checks
        runner(depth[0][:, :, :-1], obs[0], got_s)


def test_decision_with_the_onnx_runner_flies_as_with_torch():
    model = _policy(**SMALL)
    torch_decision = Decision(model, 2.0, 0.2)
    onnx_decision = Decision(OnnxPolicy.from_policy(model), 2.0, 0.2)
    assert onnx_decision.name == torch_decision.name == "fly360"
    g = torch.Generator().manual_seed(1)
    for episode in range(2):  # reset: a fresh recurrent state in both
        torch_decision.reset()
        onnx_decision.reset()
        for i in range(5):
            tel = Telemetry(p=np.array([0.1 * i, 0.0, 1.5]), v=np.array([0.3, 0.1 * episode, 0.0]), yaw=0.2 * i)
            goal = np.array([2.0, 1.0, 1.5])
            depth = 0.5 + 10 * torch.rand(1, 1, 16, 32, generator=g)
            u_torch, u_onnx = torch_decision(tel, goal, depth), onnx_decision(tel, goal, depth)
            assert u_onnx.shape == (3,) and np.abs(u_onnx - u_torch).max() < 1e-4


def test_runtime_selection(ckpt, monkeypatch, capsys):
    args = build_parser().parse_args(["fly"])
    assert args.runtime == "auto"
    assert build_parser().parse_args(["fly", "--runtime", "onnx"]).runtime == "onnx"
    onnx = load_policy(str(ckpt), fast=True, runtime="onnx")
    assert isinstance(onnx, OnnxPolicy) and onnx.threads == 1
    assert isinstance(load_policy(str(ckpt), fast=True, runtime="auto"), OnnxPolicy | InferencePolicy)
    assert isinstance(load_policy(str(ckpt), fast=True, runtime="torch"), InferencePolicy)
    assert not isinstance(load_policy(str(ckpt), fast=False, runtime="torch"), InferencePolicy | OnnxPolicy)
    assert load_policy(str(ckpt), fast=True).__class__ is InferencePolicy  # default: today's path
    with pytest.raises(Fly360Error, match="--runtime must be one of"):
        onnx_policy(onnx, "tensorrt")

    class Slow(torch.nn.Module):  # auto keeps the faster runtime, timed at batch 1
        def __init__(self, inner):
            super().__init__()
            self.inner, self.spec = inner, inner.spec

        def initial_state(self, *a):
            return self.inner.initial_state(*a)

        def forward(self, x, obs, state):
            time.sleep(0.002)
            return self.inner(x, obs, state)

    torch_policy = load_policy(str(ckpt), fast=True, runtime="torch")
    assert faster(Slow(onnx), torch_policy) is torch_policy and faster(onnx, Slow(torch_policy)) is onnx

    def no_export(*_a, **_k):
        raise RuntimeError("Exporting the operator 'aten::fancy' to ONNX opset version 17 is not supported.\nmore")

    monkeypatch.setattr(onnx_runner_module, "export_onnx", no_export)  # a network without ONNX support
    capsys.readouterr()
    assert isinstance(load_policy(str(ckpt), fast=True, runtime="auto"), InferencePolicy)
    note = capsys.readouterr().out
    assert note.count("\n") == 1 and "aten::fancy" in note and "running the policy in torch" in note
    with pytest.raises(Fly360Error, match=r"does not export to ONNX \(RuntimeError: Exporting the operator"):
        load_policy(str(ckpt), fast=True, runtime="onnx")

    monkeypatch.setattr(onnx_runner_module, "onnx_available", lambda: False)  # onnxruntime not installed
    assert isinstance(load_policy(str(ckpt), fast=True, runtime="auto"), InferencePolicy)
    assert capsys.readouterr().out == ""  # nothing to note: torch is simply what is there
    with pytest.raises(Fly360Error, match=re.escape("pip install 'fly360[onnx]'")):
        load_policy(str(ckpt), fast=True, runtime="onnx")
