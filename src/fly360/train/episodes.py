"""A batch of training (or validation) episodes: worlds, start, goal, limits, and spheres thrown at the drone.

Each episode is one of three kinds: ``HOVER`` (hold the start point), ``GOAL`` (fly to a point 6-20 m away)
and ``MOVING`` (follow a goal moving at constant velocity). Every episode also has 1-4 spheres that are
thrown at the drone from random directions (intercept course, optionally aimed a random distance off so that
most throws are near misses whose gradient says which way is out, optionally homing on the drone until their
last metres), again and again after they fly past, on
top of the static and moving clutter of the ``train`` world: the threat of the benchmark's hover task
(K spheres of 0.3 m at 2.5 or 5 m/s) without ever using a benchmark world.

Everything random comes from one ``numpy`` generator seeded by the caller, so a batch is a pure function
of its seed (the trainer derives it from ``(run seed, rank, iteration)``, which makes resuming exact).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from fly360.scene.generators import generate
from fly360.scene.primitives import SceneBatch
from fly360.sim import DroneState
from fly360.sim.obstacles import THROW_ELEVATION_BAND, add_spheres, launch_toward, random_directions, set_spheres
from fly360.train.config import TrainConfig

HOVER, GOAL, MOVING = 0, 1, 2
KIND_NAMES = ("hover", "goal", "moving")


class FixedThrows(NamedTuple):
    """Thrown spheres fixed for every episode (validation: the benchmark's hover setting)."""

    count: int  # spheres per episode
    speed: float  # m/s
    radius: float  # m
    distance: float | None  # start distance from the drone (m); None: drawn from ``cfg.launch_distance``


@dataclass(frozen=True)
class TrainingLauncher:
    """Spheres thrown at the drones in training: ``K`` slots per environment, ``active`` where the episode uses
    them. The benchmark's thrower is :class:`fly360.tasks.launcher.Launcher` (fixed speed and distance, straight
    throws at an aim point, no homing); this one draws every throw's settings per episode."""

    slots: Tensor  # (B, K) sphere slots in the SceneBatch
    active: Tensor  # (B, K) bool
    speed: Tensor  # (B, K) m/s
    distance: Tensor  # (B, K) start distance from the drone
    pause: Tensor  # (B, K) s between the end of a flight and the next throw
    next_launch: Tensor  # (B, K) time of the next throw (s since reset)
    directions: Tensor  # (S, B, K, 3) pre-drawn throw directions, used in turn
    miss: Tensor  # (S, B, K, 3) pre-drawn aim offsets (perpendicular to the throw), used in turn
    throws: Tensor  # (B, K) number of throws so far
    homing: Tensor  # (B, K) m: a sphere farther than this re-aims at the drone every step (0: thrown straight)

    def update(self, scenes: SceneBatch, state: DroneState) -> tuple[SceneBatch, TrainingLauncher]:
        """Steer homing spheres, then throw every sphere whose time has come at the drone's current position and
        velocity."""
        if bool((self.homing > 0).any()):
            scenes = self.steer(scenes, state)
        due = self.active & (state.t[:, None] >= self.next_launch)
        if not bool(due.any()):
            return scenes, self
        with torch.no_grad():
            dirs, miss = self.drawn(self.directions, self.throws), self.drawn(self.miss, self.throws)
            start, vel = launch_toward(state.p.detach(), dirs, self.speed, self.distance, state.v.detach(), miss)
            scenes = set_spheres(scenes, self.slots, center=start, velocity=vel, where=due)
            flight = 2.0 * self.distance / self.speed  # past the drone and as far again
            nxt = torch.where(due, state.t[:, None] + flight + self.pause, self.next_launch)
        return scenes, replace(self, next_launch=nxt, throws=self.throws + due.long())

    @staticmethod
    def drawn(table: Tensor, throw: Tensor) -> Tensor:
        """``(B, K, 3)``: each slot's entry of a pre-drawn ``(S, B, K, 3)`` table for its throw number ``(B, K)``
        (the last entry for throws past the table's end)."""
        index = throw.clamp(0, table.shape[0] - 1)
        return table.gather(0, index[None, ..., None].expand(1, *index.shape, 3))[0]

    def current_miss(self) -> Tensor:
        """``(B, K, 3)``: the aim offset of each sphere's latest throw."""
        return self.drawn(self.miss, self.throws - 1)

    def thrown(self, scenes: SceneBatch) -> tuple[Tensor, Tensor, Tensor]:
        """Centres ``(B, K, 3)``, velocities ``(B, K, 3)`` and radii ``(B, K)`` of this launcher's spheres."""
        idx = self.slots[..., None].expand(*self.slots.shape, 3)
        return (
            scenes.sphere_center.gather(1, idx),
            scenes.sphere_velocity.gather(1, idx),
            scenes.sphere_radius.gather(1, self.slots),
        )

    def still_homing(self, offset: Tensor, velocity: Tensor) -> Tensor:
        """``(..., B, K)`` bool: the spheres that re-aim at the drone, given ``offset`` (drone minus sphere centre)
        and their velocities ``(..., B, K, 3)``: thrown, approaching and farther than their ``homing`` distance."""
        approaching = (offset * velocity).sum(-1) > 0
        far = torch.linalg.norm(offset, dim=-1) > self.homing
        return self.active & (self.throws > 0) & (self.homing > 0) & approaching & far

    @torch.no_grad()
    def steer(self, scenes: SceneBatch, state: DroneState) -> SceneBatch:
        """Re-aim every approaching sphere farther than ``homing`` from the drone on an intercept course.

        A sphere thrown straight misses a drone that merely keeps turning (it is aimed where the drone would be
        if it flew straight on), so training on such throws alone rewards moving about blind. A homing sphere
        flies straight only over its last ``homing`` metres: to be missed, the drone must get out of its way there.
        A throw aimed off the drone (``launch_miss``) keeps re-aiming that far beside it, on its own side, so its
        straight end is a near miss of a drone that holds still, whose gradient says which way is out.
        """
        centre, velocity, _ = self.thrown(scenes)
        offset = state.p.detach()[:, None] - centre
        steer = self.still_homing(offset, velocity)
        if not bool(steer.any()):
            return scenes
        time_to_go = torch.linalg.norm(offset, dim=-1) / self.speed
        aim = offset + state.v.detach()[:, None] * time_to_go[..., None]
        heading = aim / torch.linalg.norm(aim, dim=-1, keepdim=True).clamp_min(1e-9)
        if bool(self.miss.any()):  # keep the throw's aim offset, turned square to the new course
            miss = self.current_miss()
            side = miss - (miss * heading).sum(-1, keepdim=True) * heading
            # the new course passes the aim point at |side| * cos(turn): lengthen the side to keep |miss|
            m, reach = torch.linalg.norm(miss, dim=-1), torch.linalg.norm(aim, dim=-1)
            length = m * reach / torch.sqrt((reach**2 - m**2).clamp_min(1e-9))
            aim = aim + side * (length / torch.linalg.norm(side, dim=-1).clamp_min(1e-9))[..., None]
            heading = aim / torch.linalg.norm(aim, dim=-1, keepdim=True).clamp_min(1e-9)
        return set_spheres(scenes, self.slots, velocity=heading * self.speed[..., None], where=steer)


@dataclass(frozen=True)
class Episodes:
    """B episodes ready to roll out."""

    scenes: SceneBatch  # at t = 0, thrown spheres parked
    start: Tensor  # (B, 3)
    yaw: Tensor  # (B,) initial heading
    goal: Tensor  # (B, 3) at t = 0
    goal_velocity: Tensor  # (B, 3)
    max_speed: Tensor  # (B,)
    margin: Tensor  # (B,) safety margin r
    kind: Tensor  # (B,) HOVER / GOAL / MOVING
    launcher: TrainingLauncher
    seeds: list[int]

    @property
    def batch_size(self) -> int:
        return self.start.shape[0]


def _uniform(rng: np.random.Generator, r: tuple[float, float], size: int | tuple[int, ...]) -> np.ndarray:
    return rng.uniform(r[0], r[1], size=size)


def sample_episodes(
    cfg: TrainConfig,
    rng: np.random.Generator,
    world_seeds: list[int],
    *,
    kinds: list[int] | None = None,
    launch: FixedThrows | None = None,
    max_steps: int | None = None,
) -> Episodes:
    """Episodes in the ``train`` worlds ``world_seeds`` (one per episode).

    ``kinds`` forces the episode kinds (else drawn from ``cfg.episode_mix``); ``launch`` fixes the thrown
    spheres instead of drawing them per episode.
    """
    b = len(world_seeds)
    mix = np.asarray(cfg.episode_mix, dtype=np.float64)
    kind = np.asarray(kinds) if kinds is not None else rng.choice(3, size=b, p=mix / mix.sum())
    worlds = [
        generate("train", int(s), float(_uniform(rng, cfg.world_density, 1)[0]), spawn_count=4) for s in world_seeds
    ]
    start, goal, gvel = np.zeros((b, 3)), np.zeros((b, 3)), np.zeros((b, 3))
    for i, w in enumerate(worlds):
        pts = np.asarray(w.spawn_points, dtype=np.float64).reshape(-1, 3)
        if len(pts) == 0:  # a world without free points: start high above its centre
            pts = np.array([[0.0, 0.0, 2.0]])
        start[i] = pts[rng.integers(len(pts))]
        if kind[i] == GOAL:
            az = rng.uniform(0, 2 * math.pi)
            dist = _uniform(rng, cfg.goal_distance, 1)[0]
            goal[i] = start[i] + dist * np.array([math.cos(az), math.sin(az), 0.0])
            goal[i, 2] = start[i, 2] + rng.uniform(-0.5, 0.5)
        else:
            goal[i] = start[i]
        if kind[i] == MOVING:
            az = rng.uniform(0, 2 * math.pi)
            gvel[i] = _uniform(rng, cfg.goal_speed, 1)[0] * np.array([math.cos(az), math.sin(az), 0.0])
    yaw = rng.uniform(-math.pi, math.pi, size=b)
    max_speed = _uniform(rng, cfg.max_speed, b)
    margin = _uniform(rng, cfg.margin, b)

    scenes = SceneBatch.from_scenes(worlds)
    if launch is None:
        k_max = max(1, cfg.launch_count[1])
        count = rng.integers(cfg.launch_count[0], cfg.launch_count[1] + 1, size=b)
        speed = _uniform(rng, cfg.launch_speed, (b, k_max))
        radius = _uniform(rng, cfg.launch_radius, (b, k_max))
    else:
        launch = FixedThrows(*launch)
        k_max = max(1, launch.count)
        count = np.full(b, launch.count)
        speed = np.full((b, k_max), launch.speed)
        radius = np.full((b, k_max), launch.radius)
    distance = _uniform(rng, cfg.launch_distance, (b, k_max))  # drawn in any case: the stream stays the same
    if launch is not None and launch.distance is not None:
        distance = np.full((b, k_max), launch.distance)
    pause = _uniform(rng, cfg.launch_pause, (b, k_max))
    first = rng.uniform(0.0, 1.0, size=(b, k_max)) * (distance / speed)  # staggered first throws
    steps = max_steps or max(cfg.rollout_steps, cfg.val_steps)
    shortest_flight = float((2 * distance / speed + pause).min())
    n_dirs = int(1.5 * steps / 15.0 / shortest_flight) + 2  # enough throws for the episode (dt jitter included)
    seed_dirs = int(rng.integers(2**31))
    f32 = torch.float32
    scenes, slots = add_spheres(scenes, k_max, torch.as_tensor(radius, dtype=f32))  # parked far away, at rest
    gen = torch.Generator().manual_seed(seed_dirs)
    band = cfg.launch_elevation if launch is None else THROW_ELEVATION_BAND
    directions = random_directions(
        (n_dirs, b, k_max), min_elevation_deg=band[0], max_elevation_deg=band[1], generator=gen
    )
    miss_range = cfg.launch_miss if launch is None else (0.0, 0.0)  # validation aims like the benchmark
    miss = torch.zeros(n_dirs, b, k_max, 3)
    if miss_range[1] > 0:  # drawn after the directions: runs without misses keep their random stream
        lo, hi = miss_range
        size = lo + (hi - lo) * torch.rand((n_dirs, b, k_max), generator=gen)
        side = torch.randn((n_dirs, b, k_max, 3), generator=gen)
        side = side - (side * directions).sum(-1, keepdim=True) * directions  # perpendicular to the throw
        miss = side / torch.linalg.norm(side, dim=-1, keepdim=True).clamp_min(1e-9) * size[..., None]
    homing_range = cfg.launch_homing if launch is None else (0.0, 0.0)
    homing = torch.zeros(b, k_max)
    if homing_range[1] > 0:  # drawn last: runs without homing keep their random stream
        lo, hi = homing_range
        homing = lo + (hi - lo) * torch.rand((b, k_max), generator=gen)
        if cfg.launch_straight_share > 0:  # drawn after the homing distances: runs without it keep their stream
            straight = torch.rand((b, k_max), generator=gen) < cfg.launch_straight_share
            homing = torch.where(straight, 0.0, homing)
    launcher = TrainingLauncher(
        slots=slots,
        active=torch.as_tensor(np.arange(k_max)[None, :] < count[:, None]),
        speed=torch.as_tensor(speed, dtype=f32),
        distance=torch.as_tensor(distance, dtype=f32),
        pause=torch.as_tensor(pause, dtype=f32),
        next_launch=torch.as_tensor(first, dtype=f32),
        directions=directions,
        miss=miss,
        throws=torch.zeros(b, k_max, dtype=torch.long),
        homing=homing,
    )

    def t(x: np.ndarray) -> Tensor:
        return torch.as_tensor(x, dtype=f32)

    return Episodes(
        scenes=scenes, start=t(start), yaw=t(yaw), goal=t(goal), goal_velocity=t(gvel), max_speed=t(max_speed),
        margin=t(margin), kind=torch.as_tensor(kind, dtype=torch.long), launcher=launcher,
        seeds=[int(s) for s in world_seeds],
    )  # fmt: skip


def to_device(ep: Episodes, device: torch.device | str) -> Episodes:
    """The same episodes with every tensor on ``device``."""
    lau = ep.launcher
    launcher = TrainingLauncher(*(getattr(lau, f).to(device) for f in lau.__dataclass_fields__))
    return Episodes(
        scenes=ep.scenes.to(device), start=ep.start.to(device), yaw=ep.yaw.to(device), goal=ep.goal.to(device),
        goal_velocity=ep.goal_velocity.to(device), max_speed=ep.max_speed.to(device), margin=ep.margin.to(device),
        kind=ep.kind.to(device), launcher=launcher, seeds=ep.seeds,
    )  # fmt: skip
