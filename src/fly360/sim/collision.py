"""Collision response for evaluation: push out, remove inward velocity, count time in collision."""

from __future__ import annotations

from dataclasses import replace

import torch
from torch import Tensor

from fly360.scene.distance import nearest_obstacle, signed_distance
from fly360.scene.primitives import SceneBatch
from fly360.sim.clearance import sub_points, sub_times
from fly360.sim.state import DroneState


@torch.no_grad()
def resolve_collisions(state: DroneState, scenes: SceneBatch, drone_radius: Tensor | float, *,
                       p_prev: Tensor | None = None, substeps: int = 4, iterations: int = 3,
                       tolerance: float = 1e-4) -> DroneState:  # fmt: skip
    """Resolve penetrations of drones (spheres of ``drone_radius``, scalar or ``(B,)``) after a step.

    ``scenes`` is the scene at the state's time. A drone closer than ``drone_radius`` to an obstacle is
    pushed out along the obstacle's normal to exactly ``drone_radius`` and loses the component of its
    velocity (relative to the obstacle's) that points into it; the episode continues. With ``p_prev``
    (the position before the step) the motion is checked at sub-points and the drone is stopped where it
    first touches an obstacle (bisection between the last free and the first penetrating sub-point; the
    rest of that step's motion is dropped), so a drone cannot pass through an obstacle at least
    ``|step| / substeps`` thick, and it is pushed out of the side it came from. A few ``iterations``
    handle corners between two obstacles. Environments penetrating deeper than ``tolerance`` get
    ``in_collision`` set and ``state.dt`` added to ``collision_time``. Evaluation only: no gradient.
    """
    b = state.batch_size
    p, v = state.p.detach(), state.v.detach()
    r = torch.as_tensor(drone_radius, dtype=p.dtype, device=p.device).expand(b)
    hit = torch.zeros(b, dtype=torch.bool, device=p.device)
    if p_prev is not None:
        p, hit = _first_contact(p_prev.detach(), p, scenes, r - tolerance, state.dt, substeps)
    for _ in range(iterations):
        near = nearest_obstacle(p[:, None], scenes)
        d, q, n, w = near.distance[:, 0], near.point[:, 0], near.normal[:, 0], near.velocity[:, 0]
        hit |= d < r - tolerance
        push = d < r
        p = torch.where(push[:, None], q + n * r[:, None], p)
        inward = ((v - w) * n).sum(-1).clamp(max=0.0)
        v = torch.where(push[:, None], v - inward[:, None] * n, v)
    return replace(state, p=p, v=v, collision_time=state.collision_time + state.dt * hit, in_collision=hit)


def _first_contact(p_prev: Tensor, p: Tensor, scenes: SceneBatch, limit: Tensor, dt: Tensor, substeps: int,
                   bisections: int = 12) -> tuple[Tensor, Tensor]:  # fmt: skip
    """Position along ``p_prev -> p`` where the clearance first drops below ``limit`` ``(B,)``, and a hit flag.

    Returns ``p`` itself where no sub-point penetrates. The contact position returned lies just inside
    the limit (within ``|step| / substeps / 2**bisections``) so the push-out uses the entry side's normal.
    """
    b = p.shape[0]
    x, s = sub_points(p_prev, p, substeps)
    pen = signed_distance(x[:, 1:], scenes, sub_times(s[1:], dt, b)) < limit[:, None]
    hit = pen.any(1)
    first = pen.to(torch.int8).argmax(1)  # index into s[1:]; 0 where none
    s_hi = s[1:][first]
    s_lo = s[first]
    delta, dt = p - p_prev, dt.reshape(b)
    for _ in range(bisections):
        mid = 0.5 * (s_lo + s_hi)
        d = signed_distance((p_prev + mid[:, None] * delta)[:, None], scenes, ((mid - 1.0) * dt)[:, None])
        inside = d[:, 0] < limit
        s_hi = torch.where(inside, mid, s_hi)
        s_lo = torch.where(inside, s_lo, mid)
    contact = p_prev + s_hi[:, None] * delta
    return torch.where(hit[:, None], contact, p), hit
