"""Differentiable clearance along a step of motion, and the approach speed toward the nearest obstacle.

The nearest-point search is not differentiated: it runs under ``no_grad`` and the distance is rebuilt
as ``(x - q) . n`` with the nearest point ``q`` and outward normal ``n`` held constant, so the gradient
w.r.t. the drone position is the normal (docs/architecture.md, Simulator).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from fly360.errors import Fly360Error
from fly360.scene.distance import nearest_obstacle
from fly360.scene.primitives import SceneBatch


@dataclass(frozen=True)
class Clearance:
    """Closest approach of B drones to any obstacle over one step."""

    distance: Tensor  # (B,) signed clearance (min over sub-points), differentiable w.r.t. the positions
    point: Tensor  # (B, 3) nearest obstacle point at the critical sub-point (no gradient)
    normal: Tensor  # (B, 3) outward normal there (points from the obstacle toward the drone)
    obstacle_velocity: Tensor  # (B, 3) velocity of that obstacle
    fraction: Tensor  # (B,) where along the step the minimum lies (0 = p_prev, 1 = p_next)

    def approach_speed(self, v: Tensor) -> Tensor:
        """``max((v - v_obstacle) . direction to the obstacle, 0)`` ``(B,)``, without gradient."""
        return torch.relu(-((v.detach() - self.obstacle_velocity) * self.normal).sum(-1))


def sub_points(p_prev: Tensor, p_next: Tensor, substeps: int) -> tuple[Tensor, Tensor]:
    """``substeps + 1`` evenly spaced points ``(B, S, 3)`` from ``p_prev`` to ``p_next`` and their fractions."""
    if int(substeps) < 1:
        raise Fly360Error(f"substeps must be >= 1, got {substeps}")
    if p_prev.shape != p_next.shape or p_prev.dim() != 2 or p_prev.shape[1] != 3:
        raise Fly360Error(f"p_prev and p_next must both be (B, 3), got {tuple(p_prev.shape)}, {tuple(p_next.shape)}")
    s = torch.linspace(0.0, 1.0, int(substeps) + 1, dtype=p_next.dtype, device=p_next.device)
    return p_prev[:, None] + s[None, :, None] * (p_next - p_prev)[:, None], s


def sub_times(s: Tensor, dt: Tensor | float | None, batch: int) -> Tensor | None:
    """Time offsets ``(B, S)`` of the sub-points relative to the end of the step (``None`` when static)."""
    if dt is None:
        return None
    dt = torch.as_tensor(dt, dtype=s.dtype, device=s.device).reshape(-1, 1).expand(batch, 1)
    return (s[None, :] - 1.0) * dt


def clearance(p_prev: Tensor, p_next: Tensor, scenes: SceneBatch, substeps: int = 4,
              dt: Tensor | float | None = None) -> Clearance:  # fmt: skip
    """Minimum signed distance to the obstacles along the straight motion ``p_prev -> p_next`` ``(B, 3)``.

    Evaluated at ``substeps + 1`` evenly spaced sub-points (both ends included), so an obstacle at least
    ``|p_next - p_prev| / substeps`` thick along the path cannot be stepped over. ``scenes`` is the scene
    at the end of the step; with ``dt`` (scalar or ``(B,)``) moving obstacles are taken back to each
    sub-point's time (``center + velocity * (s - 1) dt``), otherwise they are treated as static over the step.
    Environments with no obstacle at all get ``+inf``.
    """
    x, s = sub_points(p_prev, p_next, substeps)
    with torch.no_grad():
        near = nearest_obstacle(x.detach(), scenes, sub_times(s, dt, x.shape[0]))
    d = ((x - near.point) * near.normal).sum(-1)
    found = torch.isfinite(near.distance)
    d = torch.where(found, d, near.distance)
    k = near.distance.argmin(1, keepdim=True)  # (B, 1)
    k3 = k[..., None].expand(-1, 1, 3)
    return Clearance(
        distance=d.gather(1, k)[:, 0],
        point=near.point.gather(1, k3)[:, 0],
        normal=near.normal.gather(1, k3)[:, 0],
        obstacle_velocity=near.velocity.gather(1, k3)[:, 0],
        fraction=s[k[:, 0]],
    )
