"""The paper's training objective (appendix "Detailed Objective"), as pure functions over a rollout.

All inputs are time-major ``(T, B, ...)`` tensors collected along a differentiable rollout. Every term is
averaged over time and batch, then weighted; ``rollout_loss`` returns each weighted term and their sum.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from fly360.errors import Fly360Error, require_number

TRACKING_FORMS = ("paper", "lineage")
LEADING_WINDOW_FORMS = ("lineage",)  # forms that need whole rollouts of at least the window


@dataclass(frozen=True)
class LossWeights:
    """Coefficients of the paper's training table (appendix "Training Details") and the tracking term's form."""

    tracking: float = 1.0  # SmoothL1 of the averaged velocity against the target velocity
    avoid: float = 1.5  # relu(1 - d)^2 v_to
    collide: float = 2.0  # softplus(-gamma d) v_to
    collide_sharpness: float = 32.0  # gamma in softplus(-gamma d)
    acceleration: float = 0.01  # |a|^2
    jerk: float = 0.001  # |da/dt|^2
    velocity_prediction: float = 2.0  # |v_hat - v|^2, summed over the three components
    moving_average_steps: int = 30  # the tracking term's window (steps)
    min_approach_speed: float = 1.0  # v_to is clamped from below and carries no gradient
    # "paper": SmoothL1 per component of (mean of v over steps t-29..t) - target_t (the appendix's formula);
    # "lineage": SmoothL1 of the norm of (mean of v over steps t..t+29) - target_t (the lineage's training script;
    # whole rollouts only). docs/experiments.md, "The lineage tracking window".
    tracking_form: str = "paper"

    def __post_init__(self) -> None:
        if self.tracking_form not in TRACKING_FORMS:
            raise Fly360Error(f"loss weight tracking_form must be one of {', '.join(TRACKING_FORMS)}, "
                             f"got {self.tracking_form!r}")  # fmt: skip
        for name, value in self.as_dict().items():
            if name == "tracking_form":
                continue
            positive = name in ("collide_sharpness", "moving_average_steps")
            require_number(value, f"loss weight {name}", positive=positive, integer=name == "moving_average_steps")

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def causal_moving_average(x: Tensor, window: int) -> Tensor:
    """Mean of the last ``window`` steps (fewer at the start) along dim 0 of ``(T, ...)``."""
    if window < 1:
        raise ValueError(f"moving-average window must be >= 1, got {window}")
    csum = torch.cumsum(x, 0)
    lagged = torch.zeros_like(csum)
    if x.shape[0] > window:
        lagged = torch.cat([torch.zeros_like(csum[:window]), csum[:-window]], 0)
    steps = torch.arange(1, x.shape[0] + 1, device=x.device, dtype=x.dtype).clamp_max(window)
    return (csum - lagged) / steps.reshape(-1, *([1] * (x.dim() - 1)))


def _leading_average(velocity: Tensor, target: Tensor, window: int, context: int) -> tuple[Tensor, Tensor]:
    """Mean velocity over steps ``t .. t + window - 1`` and the target of step ``t``, for every ``t`` with a
    whole window inside the rollout: ``(T - window + 1, B, 3)`` each."""
    if context:
        raise ValueError("the lineage tracking form needs the whole rollout: use tbptt_window 0")
    steps = velocity.shape[0]
    if steps < window:
        raise ValueError(f"the lineage tracking form needs at least {window} steps (the window), got {steps}")
    # the trailing mean ending at step t + window - 1 is the leading mean starting at t
    return causal_moving_average(velocity, window)[window - 1 :], target[: steps - window + 1]


def _smooth_l1(a: Tensor, b: Tensor, of_norm: bool) -> Tensor:
    """SmoothL1 of ``a - b`` ``(..., 3)``: summed over the components, or of the difference's norm."""
    if of_norm:
        error = torch.linalg.vector_norm(a - b, dim=-1)
        return F.smooth_l1_loss(error, torch.zeros_like(error), reduction="none")
    return F.smooth_l1_loss(a, b, reduction="none").sum(-1)


def rollout_loss(
    *,
    velocity: Tensor,
    target_velocity: Tensor,
    clearance: Tensor,
    approach_speed: Tensor,
    acceleration: Tensor,
    velocity_estimate: Tensor,
    dt: Tensor,
    weights: LossWeights = LossWeights(),
    context: int = 0,
) -> dict[str, Tensor]:
    """Weighted loss terms of one rollout.

    ``context``: the first ``context`` steps are history only (truncated back-propagation windows pass the
    previous window's last steps, detached): they feed the moving average and the first jerk but are
    excluded from every mean.

    velocity, target_velocity, acceleration, velocity_estimate: ``(T, B, 3)`` world (or any common) frame.
    clearance: ``(T, B)`` distance to the nearest obstacle minus the episode's safety margin (``d``).
    approach_speed: ``(T, B)`` speed toward the nearest obstacle (clamped to >= 1 and detached here).
    dt: ``(T, B)`` or ``(T, 1)`` step durations, for the jerk. The tracking term takes no gradient through
    ``target_velocity``. The lineage form's tracking term averages over the steps that have a whole leading
    window, and ``context`` must be 0.
    """
    w = weights
    c = int(context)
    if not 0 <= c < velocity.shape[0]:
        raise ValueError(f"context must be in [0, {velocity.shape[0]}), got {context}")
    if w.tracking_form == "lineage":
        v_avg, target = _leading_average(velocity, target_velocity, w.moving_average_steps, c)
    else:
        v_avg, target = causal_moving_average(velocity, w.moving_average_steps)[c:], target_velocity[c:]
    # per episode over time, then over episodes (equal here; this order is the one the shipped runs used)
    tracking = _smooth_l1(v_avg, target.detach(), of_norm=w.tracking_form == "lineage").mean(0).mean()
    v_to = approach_speed[c:].detach().clamp_min(w.min_approach_speed)
    avoid = (F.relu(1.0 - clearance[c:]).square() * v_to).mean()
    collide = (F.softplus(-w.collide_sharpness * clearance[c:]) * v_to).mean()
    acc = acceleration[c:].square().sum(-1).mean()
    # before the first step the drone commands hover (zero acceleration), so every step has a jerk and the
    # windows of truncated back-propagation add up to exactly the whole rollout's mean
    previous = torch.cat([torch.zeros_like(acceleration[:1]), acceleration[:-1]])
    jerk = ((acceleration[c:] - previous[c:]) / dt[c:].unsqueeze(-1)).square().sum(-1).mean()
    vpred = (velocity_estimate[c:] - velocity[c:].detach()).square().sum(-1).mean()  # v is the target
    terms = {
        "tracking": w.tracking * tracking,
        "avoid": w.avoid * avoid,
        "collide": w.collide * collide,
        "acceleration": w.acceleration * acc,
        "jerk": w.jerk * jerk,
        "velocity_prediction": w.velocity_prediction * vpred,
    }
    terms["total"] = sum(terms.values())
    return terms
