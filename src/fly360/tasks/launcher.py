"""Obstacle launchers: K spheres per environment thrown at an aim point again and again through an episode.

Each sphere waits, is launched ``distance`` away from the aim point (random direction in an elevation band) on
a straight course at it with ``speed``, flies ``2 * distance`` (past the aim point and as far again), is parked
out of the world, rests for a random time and is launched again. Launch times are staggered at the start.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from fly360.scene.primitives import PAD_POSITION, SceneBatch
from fly360.sim.obstacles import add_spheres, launch_toward, random_directions, set_spheres


@dataclass(frozen=True)
class LaunchSettings:
    count: int
    radius: float
    speed: float
    distance: float = 8.0  # m from the aim point at launch
    rest: tuple[float, float] = (1.0, 4.0)  # s between a sphere's flights
    elevation: tuple[float, float] = (-5.0, 40.0)  # degrees, band of launch directions
    first: tuple[float, float] = (1.0, 6.0)  # s, window of the first launches


class Launcher:
    """Batched launch schedule of ``count`` spheres in each of B environments."""

    def __init__(self, scenes: SceneBatch, settings: LaunchSettings, generator: torch.Generator) -> None:
        self.settings = settings
        self.generator = generator
        self.scenes, self.slots = add_spheres(scenes, settings.count, settings.radius)
        b, k = self.slots.shape
        dtype = scenes.sphere_center.dtype
        lo, hi = settings.first
        self.active = torch.zeros(b, k, dtype=torch.bool)
        self.launched_at = torch.zeros(b, k, dtype=dtype)
        self.next_launch = lo + (hi - lo) * torch.rand(b, k, generator=generator, dtype=dtype)
        self.flight_time = 2.0 * settings.distance / settings.speed
        self.launches = torch.zeros(b, k, dtype=torch.int64)

    def update(self, scenes: SceneBatch, t: Tensor, aim: Tensor, aim_velocity: Tensor | None) -> SceneBatch:
        """Park spheres whose flight is over and launch those whose time has come, at ``aim`` ``(B, 3)``.

        ``t`` ``(B,)`` is the current time and ``scenes`` the batch at that time; returns the updated batch.
        """
        s, k = self.settings, self.slots.shape[1]
        if k == 0:
            return scenes
        t = t[:, None].to(self.launched_at.dtype)
        expired = self.active & (t - self.launched_at >= self.flight_time)
        if bool(expired.any()):
            lo, hi = s.rest
            rest = lo + (hi - lo) * torch.rand(expired.shape, generator=self.generator, dtype=t.dtype)
            self.next_launch = torch.where(expired, t + rest, self.next_launch)
            self.active = self.active & ~expired
            parked = torch.full((*expired.shape, 3), PAD_POSITION, dtype=t.dtype)
            scenes = set_spheres(scenes, self.slots, center=parked, velocity=torch.zeros_like(parked), where=expired)
        launch = ~self.active & (t >= self.next_launch)
        if bool(launch.any()):
            dirs = random_directions(
                tuple(launch.shape), min_elevation_deg=s.elevation[0], max_elevation_deg=s.elevation[1],
                generator=self.generator, dtype=t.dtype,
            )  # fmt: skip
            start, velocity = launch_toward(aim.to(t.dtype), dirs, s.speed, s.distance, aim_velocity)
            scenes = set_spheres(scenes, self.slots, center=start, velocity=velocity, where=launch)
            self.active = self.active | launch
            self.launched_at = torch.where(launch, t, self.launched_at)
            self.launches += launch.long()
        return scenes

    def centres(self, scenes: SceneBatch) -> Tensor:
        """``(B, K, 3)`` centres of the launched spheres (parked ones far away)."""
        rows = torch.arange(self.slots.shape[0])[:, None]
        return scenes.sphere_center[rows, self.slots]

    def swept_hit(self, p_prev: Tensor, p: Tensor, scenes: SceneBatch, dt: Tensor, drone_radius: float) -> Tensor:
        """``(B,)``: a launched sphere came within ``drone_radius`` of the drone during the last step.

        Exact for linear relative motion over the step (no tunnelling of small fast spheres); ``scenes`` is
        the batch at the end of the step, before any relaunch.
        """
        k = self.slots.shape[1]
        if k == 0:
            return torch.zeros(p.shape[0], dtype=torch.bool)
        rows = torch.arange(self.slots.shape[0])[:, None]
        c1 = scenes.sphere_center[rows, self.slots].to(p.dtype)
        w = scenes.sphere_velocity[rows, self.slots].to(p.dtype)
        r = scenes.sphere_radius[rows, self.slots].to(p.dtype)
        rel0 = p_prev[:, None] - (c1 - w * dt[:, None, None])  # drone minus sphere at the step's start
        drel = (p - p_prev)[:, None] - w * dt[:, None, None]
        s = (-(rel0 * drel).sum(-1) / (drel * drel).sum(-1).clamp_min(1e-12)).clamp(0.0, 1.0)
        closest = torch.linalg.norm(rel0 + s[..., None] * drel, dim=-1)
        return ((closest < r + drone_radius - 1e-4) & self.active).any(1)
