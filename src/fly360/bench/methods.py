"""Which controller a benchmark method name means: the two references, or a policy checkpoint."""

from __future__ import annotations

import time
from pathlib import Path

import torch
from torch import Tensor

from fly360.cameras import Rig, erp_rig
from fly360.control import CircleTracker, Controller, GoalTracker, OracleController, PolicyController, Situation
from fly360.errors import Fly360Error
from fly360.perception.base import DepthBackend
from fly360.perception.oracle import gaussian_noise
from fly360.policies import load
from fly360.render import render
from fly360.sim import camera_pose

REFERENCES = ("no-avoid", "oracle", "circling")  # need no checkpoint and see no depth


def resolve_method(method: str | None, checkpoint: str | Path | None) -> tuple[str, str | None]:
    """``(label, checkpoint folder)`` of a benchmark run. The label of a policy comes from its checkpoint
    (:func:`fly360.policies.checkpoint.label`); a ``method`` that disagrees with it is refused, as is a
    checkpoint given to a reference. A learned method named without a checkpoint flies its shipped weights."""
    from fly360.policies.checkpoint import label
    from fly360.shipped import POLICIES, resolve_checkpoint, shipped

    if method in REFERENCES:
        if checkpoint is not None:
            raise Fly360Error(f"the {method!r} reference takes no checkpoint; drop --checkpoint {checkpoint}")
        return method, None
    if checkpoint is None:
        if method is None:
            raise Fly360Error("--method or --checkpoint is required (or --suite)")
        if method not in POLICIES:
            raise Fly360Error(f"unknown method {method!r}: one of {', '.join((*REFERENCES, *POLICIES))}, "
                              "or --checkpoint DIR for a trained policy")  # fmt: skip
        return method, str(shipped(method))
    path = resolve_checkpoint(checkpoint)
    found = label(path)
    if method is not None and method != found:
        raise Fly360Error(
            f"--method {method} disagrees with --checkpoint {checkpoint}, which holds {found!r}: "
            "drop --method (the label comes from the checkpoint) or give that method's checkpoint"
        )
    return found, str(path)


class DepthNoise:
    """Robustness study: the policy sees ``D + eps``, ``eps ~ N(0, (gamma * mean(D))^2)`` per frame."""

    def __init__(self, inner: PolicyController, gamma: float, generator: torch.Generator) -> None:
        self.inner, self.gamma, self.generator = inner, float(gamma), generator

    def reset(self, batch_size: int, done: Tensor | None = None) -> None:
        self.inner.reset(batch_size, done)

    def act(self, situation: Situation) -> tuple[Tensor, Tensor]:
        depth = self.inner.perceive(situation)
        return self.inner.act(situation, gaussian_noise(depth, self.gamma, self.generator))


class PerceptionController:
    """The full RGB chain in closed loop: render the RGB ERP panorama at the depth backend's size, estimate metric
    depth, min-pool it to the policy's ERP input (:class:`fly360.perception.chain.DepthChain`), run the policy.

    ``camera``: render that rig's RGB instead (e.g. ``dual_fisheye_rig``, the paper's platform) and stitch it into
    the panorama as part of perception. The renderer's truth depth is handed on only to the ``oracle`` backend.
    With ``timing``, each step's wall time of rendering (the camera), perception (stitch, estimate, downsample)
    and decision (policy) is kept in ``times`` (ms).
    """

    def __init__(self, inner: PolicyController, backend: DepthBackend, height: int | None = None,
                 timing: bool = False, camera: Rig | None = None) -> None:  # fmt: skip
        from fly360.perception.backends import backend_input_shape
        from fly360.perception.chain import DepthChain

        spec = inner.policy.spec
        if spec.rig != "erp" or spec.channels != 1:
            raise Fly360Error(
                f"--depth runs the RGB perception chain for ERP-input policies; this policy wants a {spec.rig!r} rig "
                f"with {spec.channels} channel(s) (run it without --depth)"
            )
        shape = backend_input_shape(backend)
        height = height or (shape[0] if shape is not None else spec.height)
        self.inner, self.backend = inner, backend
        self.chain = DepthChain(backend, (spec.height, spec.width), height=height, source_rig=camera,
                                max_range=inner.settings.max_range)  # fmt: skip
        self.rig = erp_rig(height, 2 * height) if camera is None else camera
        self.timing = timing
        self.times: dict[str, list[float]] = {"render": [], "perception": [], "decision": []}

    def reset(self, batch_size: int, done: Tensor | None = None) -> None:
        self.inner.reset(batch_size, done)

    def act(self, situation: Situation) -> tuple[Tensor, Tensor]:
        t0 = time.perf_counter()
        position, rotation = camera_pose(situation.state)
        s = self.inner.settings
        shot = render(situation.scenes, self.rig, position, rotation, s.max_range, rgb=True, backend=s.backend)
        erp = self.chain.source_rig is None
        rgb = shot.rgb[:, 0].permute(0, 3, 1, 2).contiguous() if erp else shot.rgb
        truth = (shot.depth[:, 0] if erp else shot.depth) if self.backend.name == "oracle" else None
        t1 = time.perf_counter()
        depth = self.chain(rgb, truth)
        t2 = time.perf_counter()
        out = self.inner.act(situation, depth)
        if self.timing:
            t3 = time.perf_counter()
            for key, dt in (("render", t1 - t0), ("perception", t2 - t1), ("decision", t3 - t2)):
                self.times[key].append(dt * 1e3)
        return out


def make_depth_backend(depth: str, checkpoint: str | Path | None, *, depth_noise: float, oracle_noise: str,
                       seed: int, max_range: float) -> DepthBackend:  # fmt: skip
    """The benchmark's depth backend; ``--depth-noise`` gamma is the oracle's gaussian model, or for another backend
    the same noise added to its estimate."""
    from fly360.perception import make_backend

    if depth == "oracle":
        noise = oracle_noise if (depth_noise > 0 or oracle_noise == "realistic") else "none"
        return make_backend("oracle", noise=noise, gamma=depth_noise, seed=int(seed) + 7919, max_range=max_range)
    options = {"max_range": max_range} if depth == "unik3d" else {}
    backend = make_backend(depth, checkpoint=checkpoint, **options)
    if depth_noise > 0:  # the robustness study on a learned backend: noise on its estimate
        from fly360.perception.oracle import GaussianNoise

        return GaussianNoise(backend, depth_noise, int(seed) + 7919)
    return backend


def make_controller(method: str, checkpoint: str | Path | None = None, *, depth_noise: float = 0.0,
                    seed: int = 0, fast: bool = True, conv_dtype: str | None = None, depth: str | None = None,
                    depth_checkpoint: str | Path | None = None, depth_height: int | None = None,
                    oracle_noise: str = "gaussian") -> Controller:  # fmt: skip
    """``no-avoid`` / ``oracle`` / ``circling``, or the policy of ``checkpoint`` (any label, e.g. ``fly360-free-yaw``).

    ``fast``: run the policy as deployed, through :func:`fly360.policies.inference.optimize_for_inference`
    (bf16 encoder where the CPU has it, int8 visual projection; actions within 1e-2 m/s of fp32, about 2x
    faster), for networks it supports; others, and ``fast=False``, run the fp32 network as trained.
    ``conv_dtype`` pins the fast path's convolutions (``None``: bf16 where the CPU has it, as deployed).
    ``depth``: run the full RGB perception chain with that depth backend (:class:`PerceptionController`).
    """
    if depth is not None and method in REFERENCES:
        raise Fly360Error(f"--depth feeds a policy; the {method!r} reference sees no depth")
    if method == "no-avoid":
        return GoalTracker()
    if method == "oracle":
        return OracleController()
    if method == "circling":
        return CircleTracker()
    if checkpoint is None:
        raise Fly360Error(
            f"method {method!r} needs --checkpoint DIR (a trained policy); only {', '.join(REFERENCES)} run without"
        )
    if not Path(checkpoint).exists():
        raise Fly360Error(f"checkpoint {checkpoint} not found (method {method!r})")
    policy = load(checkpoint)
    if fast:
        from fly360.policies.inference import optimize_for_inference

        try:
            policy = optimize_for_inference(policy, conv_dtype=conv_dtype)
        except Fly360Error:  # a network the fast path does not cover (vit-*) runs as trained
            pass
    controller = PolicyController(policy)
    if depth is not None:
        backend = make_depth_backend(depth, depth_checkpoint, depth_noise=depth_noise, oracle_noise=oracle_noise,
                                     seed=seed, max_range=controller.settings.max_range)  # fmt: skip
        return PerceptionController(controller, backend, depth_height)
    if depth_noise > 0:
        return DepthNoise(controller, depth_noise, torch.Generator().manual_seed(int(seed) + 7919))
    return controller
