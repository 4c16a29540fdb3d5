"""A batch of training (or validation) episodes: worlds, start, goal, limits, and spheres thrown at the drone.

Each episode is one of three kinds: ``HOVER`` (hold the start point), ``GOAL`` (fly to a point 6-20 m away)
and ``MOVING`` (follow a goal moving at constant velocity). Every episode also has spheres that are thrown at
the drone from random directions (intercept course, optionally homing on the drone until their last metres),
again and again after they fly past, on top of the static and moving clutter of the ``train`` world: the
threat of the benchmark's hover task (K spheres of 0.3 m at 2.5 or 5 m/s) without ever using a benchmark world.

Everything random comes from one ``numpy`` generator seeded by the caller, so a batch is a pure function
of its seed (the trainer derives it from ``(run seed, rank, iteration)``, which makes resuming exact).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from fly360.scene.generators import generate
from fly360.scene.primitives import SceneBatch
from fly360.sim.launcher import Launcher
from fly360.sim.obstacles import THROW_ELEVATION_BAND, add_spheres, random_directions
from fly360.train.config import TrainConfig

HOVER, GOAL, MOVING = 0, 1, 2
KIND_NAMES = ("hover", "goal", "moving")


class FixedThrows(NamedTuple):
    """Thrown spheres fixed for every episode (validation: the benchmark's hover setting)."""

    count: int  # spheres per episode
    speed: float  # m/s
    radius: float  # m
    distance: float  # start distance from the drone (m)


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
    launcher: Launcher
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
    if launch is not None:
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
    homing_range = cfg.launch_homing if launch is None else (0.0, 0.0)  # validation throws like the benchmark
    homing = torch.zeros(b, k_max)
    if homing_range[1] > 0:  # drawn last: runs without homing keep their random stream
        lo, hi = homing_range
        homing = lo + (hi - lo) * torch.rand((b, k_max), generator=gen)
    zeros = torch.zeros(b, k_max, dtype=f32)
    launcher = Launcher(
        slots=slots,
        active=torch.as_tensor(np.arange(k_max)[None, :] < count[:, None]),
        speed=torch.as_tensor(speed, dtype=f32),
        distance=torch.as_tensor(distance, dtype=f32),
        homing=homing,
        next_launch=torch.as_tensor(first, dtype=f32),
        launched_at=zeros,
        flying=torch.zeros(b, k_max, dtype=torch.bool),
        throws=torch.zeros(b, k_max, dtype=torch.long),
        directions=directions,
        pause=torch.as_tensor(pause, dtype=f32),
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
    return Episodes(
        scenes=ep.scenes.to(device), start=ep.start.to(device), yaw=ep.yaw.to(device), goal=ep.goal.to(device),
        goal_velocity=ep.goal_velocity.to(device), max_speed=ep.max_speed.to(device), margin=ep.margin.to(device),
        kind=ep.kind.to(device), launcher=ep.launcher.to(device), seeds=ep.seeds,
    )  # fmt: skip
