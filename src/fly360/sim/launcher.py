"""Thrown spheres: K slots per environment, each thrown at an aim point again and again through an episode.

One launcher serves training episodes and the benchmark tasks (and the simulated MAVLink vehicle); they differ
only in where each throw's settings come from:

* the benchmark fixes them (:meth:`Launcher.fixed` from :class:`LaunchSettings`): one speed, distance and
  radius for every sphere, directions drawn at each launch from the task's generator in an elevation band, and
  after each flight the sphere is parked out of the world and rests a random time before its next throw;
* training draws them per episode and sphere (``fly360.train.episodes``): speeds, distances, a fixed pause,
  directions pre-drawn in a table used throw after throw, and spheres that home on the drone until their
  last metres; a sphere flies on after its pass until it is thrown again.

A throw starts ``distance`` from the aim point, in a direction within the elevation band, on a straight course at
it (first-order intercept of the aim's velocity when given) at ``speed``; its flight lasts ``2 distance / speed``
(past the aim point and as far again). The launcher is an immutable batch: :meth:`update` returns the scene
batch and the launcher after the step.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch
from torch import Tensor

from fly360.scene.primitives import PAD_POSITION, SceneBatch
from fly360.sim.obstacles import THROW_ELEVATION_BAND, add_spheres, launch_toward, random_directions, set_spheres


@dataclass(frozen=True)
class LaunchSettings:
    """The benchmark's throws: the same for every sphere of every trial."""

    count: int  # spheres per environment (K)
    radius: float  # m
    speed: float  # m/s
    distance: float = 8.0  # m from the aim point at launch
    rest: tuple[float, float] = (1.0, 4.0)  # s between a sphere's flights, drawn per rest
    elevation: tuple[float, float] = (-5.0, 40.0)  # degrees, band of launch directions
    first: tuple[float, float] = (1.0, 6.0)  # s, window of the first launches


@dataclass(frozen=True)
class Launcher:
    """``K`` thrown-sphere slots in each of ``B`` environments (tensors ``(B, K)`` unless noted)."""

    slots: Tensor  # sphere slots in the SceneBatch
    active: Tensor  # bool: the slot is used in this environment
    speed: Tensor  # m/s
    distance: Tensor  # m from the aim point at launch
    homing: Tensor  # m: farther than this from the aim, an approaching sphere re-aims every step (0: straight)
    next_launch: Tensor  # s since the start: the slot's next throw
    launched_at: Tensor  # s: the latest throw
    flying: Tensor  # bool: thrown and not yet parked (parking launchers only)
    throws: Tensor  # int64: throws so far
    # (S, B, K, 3) directions used throw after throw; None: drawn at each launch from ``generator``
    directions: Tensor | None = None
    pause: Tensor | None = None  # s after a flight before the next throw; None: park, then rest a drawn time
    rest: tuple[float, float] = (1.0, 4.0)  # s, the drawn rest of a parking launcher
    elevation: tuple[float, float] = THROW_ELEVATION_BAND  # degrees, band of drawn directions
    generator: torch.Generator | None = None  # draws of directions and rests

    @staticmethod
    def fixed(scenes: SceneBatch, settings: LaunchSettings, generator: torch.Generator) -> tuple[SceneBatch, Launcher]:
        """The benchmark's launcher: ``settings.count`` spheres per environment, first throws staggered over
        ``settings.first``; returns the scene batch with the spheres added (parked) and the launcher."""
        scenes, slots = add_spheres(scenes, settings.count, settings.radius)
        b, k = slots.shape
        dtype = scenes.sphere_center.dtype
        lo, hi = settings.first
        first = lo + (hi - lo) * torch.rand(b, k, generator=generator, dtype=dtype)

        def full(value: float) -> Tensor:
            return torch.full((b, k), float(value), dtype=dtype)

        return scenes, Launcher(
            slots=slots, active=torch.ones(b, k, dtype=torch.bool), speed=full(settings.speed),
            distance=full(settings.distance), homing=full(0.0), next_launch=first, launched_at=full(0.0),
            flying=torch.zeros(b, k, dtype=torch.bool), throws=torch.zeros(b, k, dtype=torch.int64),
            rest=settings.rest, elevation=settings.elevation, generator=generator,
        )  # fmt: skip

    @property
    def flight_time(self) -> Tensor:
        """``(B, K)`` s: past the aim point and as far again."""
        return 2.0 * self.distance / self.speed

    def update(self, scenes: SceneBatch, t: Tensor, aim: Tensor, aim_velocity: Tensor | None = None
               ) -> tuple[SceneBatch, Launcher]:  # fmt: skip
        """One step at time ``t`` ``(B,)``: steer homing spheres, park those whose flight is over (parking
        launchers), throw those whose time has come at ``aim`` ``(B, 3)`` (moving at ``aim_velocity``).

        ``scenes`` is the batch at ``t``; returns it updated and the launcher after the step.
        """
        if self.slots.shape[1] == 0:
            return scenes, self
        with torch.no_grad():
            aim = aim.detach()
            aim_velocity = None if aim_velocity is None else aim_velocity.detach()
            if bool((self.homing > 0).any()):
                scenes = self._steer(scenes, aim, aim_velocity)
            t = t.detach()[:, None].to(self.launched_at.dtype)
            out = self
            if self.pause is None:
                scenes, out = out._park(scenes, t)
            return out._launch(scenes, t, aim, aim_velocity)

    def _park(self, scenes: SceneBatch, t: Tensor) -> tuple[SceneBatch, Launcher]:
        """Park the spheres whose flight is over and draw their rest."""
        expired = self.flying & (t - self.launched_at >= self.flight_time)
        if not bool(expired.any()):
            return scenes, self
        lo, hi = self.rest
        rest = lo + (hi - lo) * torch.rand(expired.shape, generator=self.generator, dtype=t.dtype)
        parked = torch.full((*expired.shape, 3), PAD_POSITION, dtype=t.dtype)
        scenes = set_spheres(scenes, self.slots, center=parked, velocity=torch.zeros_like(parked), where=expired)
        return scenes, replace(self, flying=self.flying & ~expired,
                               next_launch=torch.where(expired, t + rest, self.next_launch))  # fmt: skip

    def _launch(self, scenes: SceneBatch, t: Tensor, aim: Tensor, aim_velocity: Tensor | None
                ) -> tuple[SceneBatch, Launcher]:  # fmt: skip
        due = self.active & ~self.flying & (t >= self.next_launch)
        if not bool(due.any()):
            return scenes, self
        if self.directions is None:
            lo, hi = self.elevation
            dirs = random_directions(tuple(due.shape), min_elevation_deg=lo, max_elevation_deg=hi,
                                     generator=self.generator, dtype=t.dtype)  # fmt: skip
        else:
            index = self.throws.clamp(0, self.directions.shape[0] - 1)  # the table's last entry past its end
            dirs = self.directions.gather(0, index[None, ..., None].expand(1, *index.shape, 3))[0]
        start, velocity = launch_toward(aim.to(t.dtype), dirs, self.speed, self.distance, aim_velocity)
        scenes = set_spheres(scenes, self.slots, center=start, velocity=velocity, where=due)
        if self.pause is None:
            flying, next_launch = self.flying | due, self.next_launch
        else:
            flying, next_launch = self.flying, torch.where(due, t + self.flight_time + self.pause, self.next_launch)
        return scenes, replace(self, flying=flying, next_launch=next_launch, throws=self.throws + due.long(),
                               launched_at=torch.where(due, t, self.launched_at))  # fmt: skip

    def _steer(self, scenes: SceneBatch, aim: Tensor, aim_velocity: Tensor | None) -> SceneBatch:
        """Re-aim every approaching sphere farther than its ``homing`` distance on an intercept course.

        A sphere thrown straight misses a drone that merely keeps turning (it is aimed where the drone would be
        if it flew straight on), so training on such throws alone rewards moving about blind. A homing sphere
        flies straight only over its last ``homing`` metres: to be missed, the drone must get out of its way there.
        """
        centre, velocity, _ = self.thrown(scenes)
        offset = aim[:, None] - centre
        steer = self.still_homing(offset, velocity)
        if not bool(steer.any()):
            return scenes
        time_to_go = torch.linalg.norm(offset, dim=-1) / self.speed
        course = offset if aim_velocity is None else offset + aim_velocity[:, None] * time_to_go[..., None]
        heading = course / torch.linalg.norm(course, dim=-1, keepdim=True).clamp_min(1e-9)
        return set_spheres(scenes, self.slots, velocity=heading * self.speed[..., None], where=steer)

    def still_homing(self, offset: Tensor, velocity: Tensor) -> Tensor:
        """``(..., B, K)`` bool: the spheres that re-aim, given ``offset`` (aim minus sphere centre) and their
        velocities ``(..., B, K, 3)``: thrown, approaching and farther than their ``homing`` distance."""
        approaching = (offset * velocity).sum(-1) > 0
        far = torch.linalg.norm(offset, dim=-1) > self.homing
        return self.active & (self.throws > 0) & (self.homing > 0) & approaching & far

    def thrown(self, scenes: SceneBatch) -> tuple[Tensor, Tensor, Tensor]:
        """Centres ``(B, K, 3)``, velocities ``(B, K, 3)`` and radii ``(B, K)`` of this launcher's spheres."""
        idx = self.slots[..., None].expand(*self.slots.shape, 3)
        return (scenes.sphere_center.gather(1, idx), scenes.sphere_velocity.gather(1, idx),
                scenes.sphere_radius.gather(1, self.slots))  # fmt: skip

    def centres(self, scenes: SceneBatch) -> Tensor:
        """``(B, K, 3)`` centres of the thrown spheres (parked ones far away)."""
        return self.thrown(scenes)[0]

    def swept_hit(self, p_prev: Tensor, p: Tensor, scenes: SceneBatch, dt: Tensor, drone_radius: float) -> Tensor:
        """``(B,)``: a thrown sphere came within ``drone_radius`` of the drone during the last step.

        Exact for linear relative motion over the step (no tunnelling of small fast spheres); ``scenes`` is
        the batch at the end of the step, before any relaunch.
        """
        return self.swept_contacts(p_prev, p, scenes, dt, drone_radius).any(1)

    def swept_contacts(self, p_prev: Tensor, p: Tensor, scenes: SceneBatch, dt: Tensor, drone_radius: float
                       ) -> Tensor:  # fmt: skip
        """``(B, K)``: which thrown sphere came within ``drone_radius`` of the drone during the last step
        (:meth:`swept_hit` per slot)."""
        if self.slots.shape[1] == 0:
            return torch.zeros(p.shape[0], 0, dtype=torch.bool)
        c1, w, r = (x.to(p.dtype) for x in self.thrown(scenes))
        rel0 = p_prev[:, None] - (c1 - w * dt[:, None, None])  # drone minus sphere at the step's start
        drel = (p - p_prev)[:, None] - w * dt[:, None, None]
        s = (-(rel0 * drel).sum(-1) / (drel * drel).sum(-1).clamp_min(1e-12)).clamp(0.0, 1.0)
        closest = torch.linalg.norm(rel0 + s[..., None] * drel, dim=-1)
        return (closest < r + drone_radius - 1e-4) & self.flying

    def to(self, device: torch.device | str) -> Launcher:
        """The same launcher with every tensor on ``device``."""
        moved = {k: v.to(device) for k, v in self.__dict__.items() if isinstance(v, Tensor)}
        return replace(self, **moved)
