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

TRACKING_FORMS = ("paper", "lineage", "hover-lineage")
LEADING_WINDOW_FORMS = ("lineage", "hover-lineage")  # forms that need whole rollouts of at least the window


@dataclass(frozen=True)
class LossWeights:
    """Coefficients of ``../shared/spec/paper-tables/training.csv``, and extras not in the paper whose defaults
    leave its objective unchanged (``path``, ``pull``, ``hover_tracking``, ``tracking_form``)."""

    # 0.5 on the quick preset: more hover trials collision-free, but a followed target trailed by ~10 m
    # (docs/training-log.md, twenty-second session)
    tracking: float = 1.0
    avoid: float = 1.5
    collide: float = 2.0
    collide_sharpness: float = 32.0  # gamma in softplus(-gamma d)
    acceleration: float = 0.01
    jerk: float = 0.001
    # summed over the three components; the lineage script's mean weighs it a third as much. A third of 2.0 on the
    # quick preset's seed 1: 39/160 hover trials against 48/160 (docs/training-log.md, twenty-sixth session)
    velocity_prediction: float = 2.0
    moving_average_steps: int = 30
    min_approach_speed: float = 1.0  # v_to is clamped from below and carries no gradient
    # not in the paper, off in every preset: clearance from the straight paths of thrown spheres due within
    # path_horizon seconds (fly360.sim.clearance.path_clearance), weighted like avoid. 1.5 on the quick preset
    # scored worse on the benchmark (docs/training-log.md, seventh session)
    path: float = 0.0
    path_horizon: float = 2.0
    # not in the paper, off in every preset: the tracking term differentiated through the target velocity
    # (goal - p, clipped) instead of through the velocity, i.e. a pull back toward the goal point. The paper's
    # tracking term (as we read it) gives no gradient for where a dodge leaves the drone; pull = tracking adds
    # exactly the missing half of the full tracking gradient. 1.0 and 0.25 on the quick preset held the drone
    # nearer its point and scored worse on the benchmark (docs/training-log.md, fifteenth session)
    pull: float = 0.0
    # not in the paper (which has no episode kinds), 1.0 in every preset: a factor on the tracking (and pull)
    # term in hover episodes only. 0.5 on the quick preset: one seed held its point and gained hover trials,
    # another climbed 10 m off its point; the follow task about kept (docs/training-log.md, twenty-third session)
    hover_tracking: float = 1.0
    # "paper": the appendix's formula, SmoothL1 per component of (mean of v over steps t-29..t) - target_t.
    # "lineage": the form of the lineage's training script (DiffPhysDrone's main_cuda.py, whose coefficients and
    # zero-weight extra terms the appendix lists), SmoothL1 of the norm of (mean of v over steps t..t+29) -
    # target_t: the velocity of the next two seconds against the target now, so a step aside that comes back
    # within the window costs little. Only over the whole rollout (tbptt_window 0). The quick preset's: over four
    # seeds 45% of the benchmark's easiest hover trials collision-free against the paper form's 39% (three seeds
    # gained 26 of 320, one lost 6), holding the point as closely; it films worse (19% of the 3 m/s film trials
    # against 47%; docs/training-log.md, twenty-fifth session)
    # "hover-lineage": the lineage form in hover episodes, the paper form in goal and moving-goal episodes (each
    # episode's term a mean over its own steps), to keep the film task. On the quick preset's seed 0 it filmed no
    # better (5/20 against 4/20) and lost hover trials (114/320 against 171/320; docs/training-log.md,
    # twenty-sixth session)
    tracking_form: str = "paper"

    def __post_init__(self) -> None:
        if self.tracking_form not in TRACKING_FORMS:
            raise Fly360Error(f"loss weight tracking_form must be one of {', '.join(TRACKING_FORMS)}, "
                             f"got {self.tracking_form!r}")  # fmt: skip
        for name, value in self.as_dict().items():
            if name == "tracking_form":
                continue
            positive = name in ("collide_sharpness", "path_horizon", "moving_average_steps")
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
    path_clearance: Tensor | None = None,
    path_speed: Tensor | None = None,
    hover: Tensor | None = None,
) -> dict[str, Tensor]:
    """Weighted loss terms of one rollout.

    ``context``: the first ``context`` steps are history only (truncated back-propagation windows pass the
    previous window's last steps, detached): they feed the moving average and the first jerk but are
    excluded from every mean.

    velocity, target_velocity, acceleration, velocity_estimate: ``(T, B, 3)`` world (or any common) frame.
    clearance: ``(T, B)`` distance to the nearest obstacle minus the episode's safety margin (``d``).
    approach_speed: ``(T, B)`` speed toward the nearest obstacle (clamped to >= 1 and detached here).
    dt: ``(T, B)`` or ``(T, 1)`` step durations, for the jerk. The tracking term takes no gradient through
    ``target_velocity``; the ``pull`` term takes only that one.
    path_clearance, path_speed: ``(T, B)`` sideways clearance (margin subtracted, ``+inf`` where none) from the
    path of the most threatening thrown sphere, and that sphere's speed; needed when ``weights.path > 0``.
    hover: ``(B,)`` bool, the hover episodes, whose tracking and pull terms are scaled by
    ``weights.hover_tracking``; needed when that is not 1 and for ``tracking_form "hover-lineage"``. The
    lineage form's tracking term averages over the steps that have a whole leading window, and ``context`` must
    be 0.
    """
    w = weights
    c = int(context)
    if not 0 <= c < velocity.shape[0]:
        raise ValueError(f"context must be in [0, {velocity.shape[0]}), got {context}")
    scale: Tensor | float = 1.0
    if w.hover_tracking != 1.0:
        if hover is None:
            raise ValueError("weights.hover_tracking != 1 needs hover (which episodes hold a point)")
        scale = torch.where(hover, w.hover_tracking, 1.0).to(velocity.dtype)  # (B,), broadcast over time
    if w.tracking_form == "hover-lineage" and hover is None:
        raise ValueError("tracking_form 'hover-lineage' needs hover (which episodes hold a point)")
    windows = {}  # form -> (averaged velocity, target) over the steps the form scores
    if w.tracking_form != "lineage":
        windows["paper"] = causal_moving_average(velocity, w.moving_average_steps)[c:], target_velocity[c:]
    if w.tracking_form != "paper":
        windows["lineage"] = _leading_average(velocity, target_velocity, w.moving_average_steps, c)

    def per_episode(through_velocity: bool) -> Tensor:
        """The tracking error of each episode ``(B,)``, differentiated through the velocity or the target."""
        error = {
            form: _smooth_l1(v_avg if through_velocity else v_avg.detach(),
                             target.detach() if through_velocity else target, of_norm=form == "lineage").mean(0)
            for form, (v_avg, target) in windows.items()
        }  # fmt: skip
        if w.tracking_form == "hover-lineage":
            return torch.where(hover, error["lineage"], error["paper"])
        return error[w.tracking_form]

    tracking = (per_episode(through_velocity=True) * scale).mean()
    pull = torch.zeros((), dtype=velocity.dtype, device=velocity.device)
    if w.pull > 0:
        pull = (per_episode(through_velocity=False) * scale).mean()
    v_to = approach_speed[c:].detach().clamp_min(w.min_approach_speed)
    avoid = (F.relu(1.0 - clearance[c:]).square() * v_to).mean()
    collide = (F.softplus(-w.collide_sharpness * clearance[c:]) * v_to).mean()
    acc = acceleration[c:].square().sum(-1).mean()
    # before the first step the drone commands hover (zero acceleration), so every step has a jerk and the
    # windows of truncated back-propagation add up to exactly the whole rollout's mean
    previous = torch.cat([torch.zeros_like(acceleration[:1]), acceleration[:-1]])
    jerk = ((acceleration[c:] - previous[c:]) / dt[c:].unsqueeze(-1)).square().sum(-1).mean()
    vpred = (velocity_estimate[c:] - velocity[c:].detach()).square().sum(-1).mean()  # v is the target
    path = torch.zeros((), dtype=velocity.dtype, device=velocity.device)
    if w.path > 0:
        if path_clearance is None or path_speed is None:
            raise ValueError("weights.path > 0 needs path_clearance and path_speed")
        speed = path_speed[c:].detach().clamp_min(w.min_approach_speed)
        path = (F.relu(1.0 - path_clearance[c:]).square() * speed).mean()
    terms = {
        "tracking": w.tracking * tracking,
        "avoid": w.avoid * avoid,
        "collide": w.collide * collide,
        "acceleration": w.acceleration * acc,
        "jerk": w.jerk * jerk,
        "velocity_prediction": w.velocity_prediction * vpred,
        "path": w.path * path,
        "pull": w.pull * pull,
    }
    terms["total"] = sum(terms.values())
    return terms
