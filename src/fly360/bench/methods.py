"""Which controller a benchmark method name means: the two references, or a policy checkpoint."""

from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor

from fly360.control import Controller, GoalTracker, OracleController, PolicyController, Situation
from fly360.errors import Fly360Error
from fly360.policies import load

REFERENCES = ("no-avoid", "oracle")  # need no checkpoint and see no depth


class DepthNoise:
    """Robustness study: the policy sees ``D + eps``, ``eps ~ N(0, (gamma * mean(D))^2)`` per frame."""

    def __init__(self, inner: PolicyController, gamma: float, generator: torch.Generator) -> None:
        self.inner, self.gamma, self.generator = inner, float(gamma), generator

    def reset(self, batch_size: int, done: Tensor | None = None) -> None:
        self.inner.reset(batch_size, done)

    def act(self, situation: Situation) -> tuple[Tensor, Tensor]:
        depth = self.inner.perceive(situation)
        scale = self.gamma * depth.mean(dim=(1, 2, 3), keepdim=True)
        noise = torch.randn(depth.shape, generator=self.generator, dtype=depth.dtype)
        return self.inner.act(situation, (depth + scale * noise).clamp_min(0.0))


def make_controller(method: str, checkpoint: str | Path | None = None, *, depth_noise: float = 0.0,
                    seed: int = 0, fast: bool = True) -> Controller:  # fmt: skip
    """``no-avoid`` / ``oracle``, or the policy of ``checkpoint`` (any label, e.g. ``fly360-free-yaw``).

    ``fast``: run the policy as deployed, through :func:`fly360.policies.inference.optimize_for_inference`
    (bf16 encoder where the CPU has it, int8 visual projection; actions within 1e-2 m/s of fp32, about 2x
    faster), for networks it supports; others, and ``fast=False``, run the fp32 network as trained.
    """
    if method == "no-avoid":
        return GoalTracker()
    if method == "oracle":
        return OracleController()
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
            policy = optimize_for_inference(policy)
        except Fly360Error:  # a network the fast path does not cover (vit-*) runs as trained
            pass
    controller = PolicyController(policy)
    if depth_noise > 0:
        return DepthNoise(controller, depth_noise, torch.Generator().manual_seed(int(seed) + 7919))
    return controller
