"""ONNX export of one recurrent policy step, for onboard runtimes.

Graph inputs: ``depth (B, C, H, W)`` (already encoded, :func:`fly360.policies.encode_depth`), ``obs (B, 10)``
and one input per state tensor (``h``, or ``h`` and ``c``; batch first); outputs ``action (B, 6)`` and
``new_<name>`` per state tensor. The batch dimension is dynamic. SphereConv is a fixed Gather + weighted sum,
so no grid_sample is needed (opset 17).

:func:`check_onnx` runs a written graph in onnxruntime against the torch network over a recurrent sequence
(``fly360 export --check``); :class:`fly360.policies.onnx_runner.OnnxPolicy` runs it in ``fly360 fly``.
"""

from __future__ import annotations

import functools
import warnings
from pathlib import Path

import torch
from torch import Tensor, nn

from fly360.errors import Fly360Error
from fly360.policies.base import OBS_DIM, Policy

OPSET = 17
# Largest absolute difference, over a recurrent sequence, between onnxruntime's outputs (action in m/s, and
# each state tensor) and the torch network's that check_onnx accepts. fp32 graphs agree to about 1e-6 (only
# the summation order differs); a wrong graph or stale weights differ by far more.
CHECK_TOLERANCE = 1e-4


class _Step(nn.Module):
    def __init__(self, policy: Policy) -> None:
        super().__init__()
        self.policy = policy

    def forward(self, depth: Tensor, obs: Tensor, *state: Tensor) -> tuple[Tensor, ...]:
        action, new_state = self.policy.step(depth, obs, tuple(state))
        return (action, *new_state)


def io_names(policy: Policy) -> tuple[list[str], list[str]]:
    """ONNX input and output names of ``policy``'s step graph."""
    names = list(policy.state_names)
    return ["depth", "obs", *names], ["action", *(f"new_{n}" for n in names)]


def export_onnx(policy: Policy, out: str | Path, batch_size: int = 1) -> Path:
    """Write ``policy``'s single-step graph to ``out`` (a ``.onnx`` file) and check it with ``onnx.checker``."""
    try:
        import onnx  # extra 'onnx'; imported lazily so the package works without it
    except ImportError as e:
        raise Fly360Error("export: the onnx package is not installed: pip install 'fly360[onnx]'") from e

    out = Path(out)
    if out.suffix != ".onnx":
        raise Fly360Error(f"export: output file must end in .onnx, got {out}")
    out.parent.mkdir(parents=True, exist_ok=True)
    was_training = policy.training
    step = _Step(policy).eval()  # a fresh module is in train mode, and export restores that mode afterwards
    dev = next(policy.parameters()).device
    depth = torch.zeros(batch_size, *policy.spec.depth_shape, device=dev)
    obs = torch.zeros(batch_size, OBS_DIM, device=dev)
    state = policy.initial_state(batch_size)
    inputs, outputs = io_names(policy)
    try:
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # tracer notes on constant shapes: the step graph has fixed sizes
            torch.onnx.export(
                step,
                (depth, obs, *state),
                str(out),
                input_names=inputs,
                output_names=outputs,
                dynamic_axes={n: {0: "batch"} for n in inputs + outputs},
                opset_version=OPSET,
                dynamo=False,
                external_data=False,
            )
    finally:
        policy.train(was_training)
    onnx.checker.check_model(onnx.load(str(out)))
    return out


def check_sequence(policy: Policy, steps: int, batch: int = 1, seed: int = 0) -> tuple[Tensor, Tensor]:
    """Random but valid inputs for ``policy``: ``(T, B, C, H, W)`` encoded depth (metric depth 0.3-24 m, near
    surfaces less likely, through :func:`~fly360.policies.encode_depth`; an RGB policy gets colours in [0, 1])
    and ``(T, B, 10)`` observations (target velocity within 2 m/s, velocity, a unit up vector near vertical,
    safety radius 0.1-0.5 m)."""
    from fly360.policies.base import encode_depth

    g = torch.Generator().manual_seed(seed)
    shape = (steps, batch, *policy.spec.depth_shape)
    if policy.spec.modality == "rgb":
        image = torch.rand(shape, generator=g)
    else:
        image = encode_depth(0.3 + 23.7 * torch.rand(shape, generator=g) ** 2)
    target = torch.randn(steps, batch, 3, generator=g)
    target = target * (2.0 * torch.rand(steps, batch, 1, generator=g) / target.norm(dim=-1, keepdim=True))
    vel = target + 0.5 * torch.randn(steps, batch, 3, generator=g)
    up = torch.tensor([0.0, 0.0, 1.0]) + 0.1 * torch.randn(steps, batch, 3, generator=g)
    radius = 0.1 + 0.4 * torch.rand(steps, batch, 1, generator=g)
    obs = torch.cat([target, vel, up / up.norm(dim=-1, keepdim=True), radius], -1)
    return image, obs


def check_onnx(
    policy: Policy, path: str | Path, steps: int = 16, seed: int = 0, tolerance: float = CHECK_TOLERANCE, batch: int = 1
) -> dict:
    """Run the graph at ``path`` in onnxruntime (one thread) and ``policy`` in torch over ``steps`` recurrent
    steps of :func:`check_sequence` inputs, each carrying its own state from step to step; raise
    :class:`Fly360Error` when the largest absolute difference of the action or of any state tensor exceeds
    ``tolerance`` (:data:`CHECK_TOLERANCE`). Returns the differences (``action_max_abs_diff``,
    ``state_max_abs_diff`` and per state tensor ``state_diffs``) and the largest action seen
    (``action_max_abs``, the scale). Needs onnxruntime (``pip install 'fly360[onnx]'``)."""
    from fly360.policies.onnx_runner import OnnxPolicy

    if steps < 1:
        raise Fly360Error(f"check_onnx: steps must be at least 1, got {steps}")
    runner = OnnxPolicy(path, policy, threads=1)
    depth, obs = check_sequence(policy, steps, batch, seed)
    was_training = policy.training
    policy.eval()
    try:
        p = next(policy.parameters())
        want_state = policy.initial_state(batch, p.device, p.dtype)
        got_state = runner.initial_state(batch)
        action_diff, scale, state_diffs = 0.0, 0.0, dict.fromkeys(policy.state_names, 0.0)
        with torch.no_grad():
            for d, o in zip(depth, obs, strict=True):
                want, want_state = policy(d.to(p.device, p.dtype), o.to(p.device, p.dtype), want_state)
                got, got_state = runner(d, o, got_state)
                action_diff = _worst(action_diff, _max_abs_diff(got, want))
                scale = max(scale, float(want.abs().max()))
                for name, g_s, w_s in zip(policy.state_names, got_state, want_state, strict=True):
                    state_diffs[name] = _worst(state_diffs[name], _max_abs_diff(g_s, w_s))
    finally:
        policy.train(was_training)
    state_diff = functools.reduce(_worst, state_diffs.values(), 0.0)
    result = {
        "steps": steps, "batch": batch, "seed": seed, "tolerance": tolerance, "action_max_abs_diff": action_diff,
        "state_max_abs_diff": state_diff, "state_diffs": state_diffs, "action_max_abs": scale,
    }  # fmt: skip
    if not (action_diff <= tolerance and state_diff <= tolerance):  # a NaN fails too
        raise Fly360Error(
            f"check_onnx: {path} does not match policy {policy.name or type(policy).__name__} over {steps} steps: "
            f"max |diff| action {action_diff:.2e}, state {state_diff:.2e} > tolerance {tolerance:.0e}"
        )
    return result


def _max_abs_diff(a: Tensor, b: Tensor) -> float:
    return float((a.float().cpu() - b.float().cpu()).abs().max())


def _worst(a: float, b: float) -> float:
    """``max`` that keeps a NaN (the builtin drops one in first place)."""
    return b if b > a or b != b else a
