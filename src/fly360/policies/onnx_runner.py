"""A policy step run by onnxruntime behind the :class:`~fly360.policies.Policy` interface.

:class:`OnnxPolicy` holds the graph loaded in onnxruntime that :func:`fly360.policies.export_onnx` writes (one
recurrent step, dynamic batch) and keeps the torch policy's contract: ``forward(depth, obs, state) -> (action,
new_state)`` with the same input and state checks, ``initial_state``, ``state_names``, ``spec`` and
``input_pool``, so :class:`fly360.control.PolicyController` (and with it ``fly360 fly``'s ``Decision``) steps it
unchanged. It computes the fp32 network (the exported graph), not the reduced-precision torch fast path.

onnxruntime is the optional extra ``fly360[onnx]``; it is imported only when a graph is loaded.
"""

from __future__ import annotations

import importlib.util
import tempfile
from pathlib import Path

import torch
from torch import Tensor, nn

from fly360.errors import Fly360Error
from fly360.policies.base import Policy, StandIn, State
from fly360.policies.export import check_onnx, export_onnx, io_names

INSTALL_HINT = "pip install 'fly360[onnx]'"


def onnx_available() -> bool:
    """Whether the ONNX runtime path can run here (``onnx`` for the export, ``onnxruntime`` to run it)."""
    return all(importlib.util.find_spec(m) is not None for m in ("onnx", "onnxruntime"))


def load_graph(path: str | Path, threads: int = 1):
    """The graph at ``path`` loaded in onnxruntime on the CPU: ``threads`` intra-op threads, one inter-op,
    sequential execution."""
    try:
        import onnxruntime as ort
    except ImportError as e:
        raise Fly360Error(f"onnxruntime is not installed: {INSTALL_HINT}") from e
    options = ort.SessionOptions()
    options.intra_op_num_threads = max(1, int(threads))
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    try:
        return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    except Exception as e:  # onnxruntime's own exception types (Fail, InvalidGraph, NoSuchFile, ...)
        raise Fly360Error(f"onnxruntime cannot load {path}: {_first_line(e)}") from e


class OnnxPolicy(StandIn):
    """``source``'s step graph (the ONNX file ``path``) in onnxruntime, as a :class:`Policy`.

    ``source`` supplies the metadata only (spec, state shapes and names, input pool, name); its weights are
    those in ``path``. Tensors go in and out on the CPU in fp32. The module has one empty parameter, so that
    ``next(policy.parameters())`` names the device and dtype as it does for a torch policy.
    """

    def __init__(self, path: str | Path, source: Policy, threads: int = 1) -> None:
        super().__init__(source)
        self.anchor = nn.Parameter(torch.zeros(0), requires_grad=False)  # device/dtype for PolicyController
        self.path, self.threads = Path(path), max(1, int(threads))
        self.graph = load_graph(path, self.threads)
        self.inputs, self.outputs = io_names(source)
        got = ([i.name for i in self.graph.get_inputs()], [o.name for o in self.graph.get_outputs()])
        if got != (self.inputs, self.outputs):
            raise Fly360Error(
                f"onnx runtime: {path} has inputs {got[0]} and outputs {got[1]}, but policy {self.name} needs "
                f"{self.inputs} -> {self.outputs} (export it again with fly360 export)"
            )

    @classmethod
    def from_policy(cls, policy: Policy, threads: int = 1, check_steps: int = 4) -> OnnxPolicy:
        """Export ``policy`` to a temporary file and open it; with ``check_steps`` > 0 the graph is first
        compared with ``policy`` over that many recurrent steps (:func:`check_onnx`).

        Raises :class:`Fly360Error` (one line) when onnx/onnxruntime are missing, the network does not export
        (an operator without ONNX support), or the graph disagrees with the torch network."""
        if not onnx_available():
            raise Fly360Error(f"onnx runtime: onnx and onnxruntime are not both installed: {INSTALL_HINT}")
        with tempfile.TemporaryDirectory(prefix="fly360-onnx-") as tmp:
            path = Path(tmp) / "policy.onnx"
            try:
                export_onnx(policy, path)
            except Fly360Error:
                raise
            except Exception as e:  # torch.onnx raises many types (unsupported operator, tracer, checker)
                raise Fly360Error(
                    f"onnx runtime: policy {policy.name or type(policy).__name__} does not export to ONNX "
                    f"({type(e).__name__}: {_first_line(e)})"
                ) from e
            runner = cls(path, policy, threads)  # onnxruntime holds the loaded graph: the file may go
            if check_steps > 0:
                check_onnx(policy, path, steps=check_steps)
        return runner

    def step(self, depth: Tensor, obs: Tensor, state: State) -> tuple[Tensor, State]:
        tensors = (depth, obs, *state)  # forward checked the shapes: one tensor per graph input
        feed = {n: _array(t) for n, t in zip(self.inputs, tensors, strict=True)}
        action, *new_state = (torch.from_numpy(a) for a in self.graph.run(self.outputs, feed))
        return action, tuple(new_state)


def _array(t: Tensor):
    return t.detach().to("cpu", torch.float32).contiguous().numpy()


def _first_line(e: BaseException, limit: int = 200) -> str:
    text = (str(e).strip().splitlines() or [""])[0]
    return text if len(text) <= limit else text[: limit - 3] + "..."
