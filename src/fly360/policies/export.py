"""ONNX export of one recurrent policy step, for onboard runtimes.

Graph inputs: ``depth (B, C, H, W)`` (already encoded, :func:`fly360.policies.encode_depth`), ``obs (B, 10)``
and one input per state tensor (``h``, or ``h`` and ``c``; batch first); outputs ``action (B, 6)`` and
``new_<name>`` per state tensor. The batch dimension is dynamic. SphereConv is a fixed Gather + weighted sum,
so no grid_sample is needed (opset 17).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import torch
from torch import Tensor, nn

from fly360.errors import Fly360Error
from fly360.policies.base import OBS_DIM, Policy

OPSET = 17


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
    import onnx  # dev extra; imported lazily so the package works without it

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
