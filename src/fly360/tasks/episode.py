"""B trials of one task setting stepped together: the benchmark protocol's inner loop and the Gymnasium core."""

from __future__ import annotations

import zlib
from dataclasses import dataclass, replace

import numpy as np
import torch
from torch import Tensor

from fly360.errors import require_number
from fly360.geometry import heading_to_world
from fly360.scene.distance import nearest_obstacle
from fly360.scene.primitives import Scene, SceneBatch
from fly360.sim import DroneState, SimConfig, reset, resolve_collisions, sample_dt, step
from fly360.sim.launcher import Launcher
from fly360.sim.views import Situation
from fly360.tasks.layout import Layout
from fly360.tasks.paths import PathBatch
from fly360.tasks.placement import FreeSpace
from fly360.tasks.spec import TASKS, TaskSpec, world

DRONE_RADIUS = 0.15  # m, collision sphere of the drone
SAFETY_RADIUS = 0.2  # m, the r of the policy observation
RATE = 15.0  # Hz


@dataclass(frozen=True)
class StepRecord:
    """What happened in one control step, for B trials (all world frame)."""

    p: Tensor  # (B, 3) position after collision response
    v: Tensor  # (B, 3)
    a: Tensor  # (B, 3) realised acceleration
    yaw: Tensor  # (B,)
    goal: Tensor  # (B, 3) goal at the end of the step
    subject: Tensor  # (B, 3) what the yaw command faces
    dt: Tensor  # (B,)
    hit: Tensor  # (B,) bool: in collision during this step
    clearance: Tensor  # (B,) distance from the drone's centre to the nearest obstacle surface
    normal: Tensor  # (B, 3) outward normal there
    obstacle_velocity: Tensor  # (B, 3) velocity of that obstacle
    obstacles: Tensor  # (B, K, 3) centres of the launched spheres


class TaskBatch:
    """``trials`` trials of ``spec``; trial i plays in world seed ``seed + i`` (procedural env) and draws its
    layout from ``numpy.random.default_rng([seed + i, crc32(task)])``. One ``torch.Generator`` seeded from
    ``(seed, task, env)`` drives the simulator's randomisation and the launchers, so the same seed gives the
    same episodes bit for bit (on CPU)."""

    def __init__(self, spec: TaskSpec, trials: int, seed: int, *, cfg: SimConfig | None = None,
                 drone_radius: float = DRONE_RADIUS, safety_radius: float = SAFETY_RADIUS) -> None:  # fmt: skip
        self.spec = spec.resolved()
        require_number(trials, "trials", positive=True, integer=True)
        self.trials, self.seed = trials, int(seed)
        self.cfg = cfg or SimConfig(yaw_mode="track")
        self.drone_radius, self.safety_radius = drone_radius, safety_radius
        self.world_seeds = [self.seed + i for i in range(trials)]
        # Per-world stream: hover in park and in urban must not replay the same launches and gusts.
        key = f"{self.spec.task}/{self.spec.env}".encode()
        self.torch_seed = int(np.random.SeedSequence([self.seed, zlib.crc32(key)]).generate_state(1)[0])
        self.worlds: list[Scene] = [world(self.spec, s) for s in self.world_seeds]
        self.layouts: list[Layout] = [
            TASKS[self.spec.task].layout(
                FreeSpace(w), np.random.default_rng([s, zlib.crc32(self.spec.task.encode())]), self.spec
            )
            for w, s in zip(self.worlds, self.world_seeds, strict=True)
        ]
        self.static = SceneBatch.from_scenes(self.worlds)
        self.path = PathBatch.from_polylines([lay.path for lay in self.layouts], [lay.closed for lay in self.layouts])
        self.goal_speed = torch.tensor([lay.goal_speed for lay in self.layouts], dtype=torch.float64)
        offsets = [lay.offset for lay in self.layouts]
        # Follow: the goal rides on the target at a fixed offset in its smoothed heading frame.
        self.offset = None if offsets[0] is None else torch.tensor([(*o, 0.0) for o in offsets], dtype=torch.float64)
        self.heading_scale = self.layouts[0].heading_lag * self.layouts[0].goal_speed  # m of arc per heading lag
        subj = [lay.subject if lay.subject is not None else np.full(3, np.nan) for lay in self.layouts]
        self.fixed_subject = torch.tensor(np.array(subj), dtype=torch.float64)
        self.steps = int(round(self.spec.duration * RATE))
        self.max_speed = torch.full((trials,), self.spec.max_speed)
        self.radius = torch.full((trials,), float(safety_radius))
        self.reset()

    # --- the task's moving parts -------------------------------------------------------------------------
    def target(self, t: Tensor) -> Tensor:
        """``(B, 3)`` float64: the point moving along the path at time ``t`` (the follow task's target)."""
        return self.path.at(self.goal_speed * t.double())[0]

    def target_heading(self, t: Tensor) -> Tensor:
        """``(B,)`` float64: the target's smoothed heading (rad) at time ``t``."""
        return self.path.heading(self.goal_speed * t.double(), self.heading_scale)

    def goal(self, t: Tensor) -> Tensor:
        target = self.target(t)
        if self.offset is None:
            return target.float()
        return (target + heading_to_world(self.offset, self.target_heading(t))).float()

    def subject(self, t: Tensor) -> Tensor:
        fixed = self.fixed_subject
        return torch.where(torch.isnan(fixed), self.target(t), fixed).float()

    def yaw_command(self, p: Tensor, t: Tensor) -> Tensor:
        d = self.subject(t) - p
        return torch.atan2(d[:, 1], d[:, 0])

    def aim(self, state: DroneState) -> tuple[Tensor, Tensor | None]:
        """Where launched spheres are thrown: at the drone (intercept course) or at the goal path ahead."""
        if TASKS[self.spec.task].aim == "drone":
            return state.p, state.v
        settings = self.spec.launch_settings()
        lead_time = settings.distance / settings.speed
        return self.goal(state.t + lead_time), None

    # --- episode ----------------------------------------------------------------------------------------
    def reset(self) -> Situation:
        """Start (or restart) every trial from its layout's start, facing the subject."""
        self.generator = torch.Generator().manual_seed(self.torch_seed)
        self.scenes, self.launcher = Launcher.fixed(self.static, self.spec.launch_settings(), self.generator)
        start = self.goal(torch.zeros(self.trials))
        yaw = self.yaw_command(start, torch.zeros(self.trials))
        self.state = reset(start, self.cfg, yaw=yaw, generator=self.generator)
        self.step_count = 0
        k = self.launcher.slots.shape[1]
        self.throws_hit = torch.zeros(self.trials, dtype=torch.int64)  # throws that touched the drone
        self._counted = torch.zeros(self.trials, k, dtype=torch.int64)  # per slot: the throw last counted
        return self.situation()

    def situation(self) -> Situation:
        return Situation(self.state, self.scenes, self.goal(self.state.t), self.max_speed, self.radius)

    @torch.no_grad()
    def advance(self, u: Tensor, v_hat: Tensor) -> StepRecord:
        """One control step: dynamics, obstacle motion and launches, collision response, clearance."""
        state, cfg = self.state, self.cfg
        dt = sample_dt(self.trials, cfg, generator=self.generator)
        p_prev, ct_prev = state.p, state.collision_time
        state = step(state, u.detach().float(), v_hat.detach().float(), self.yaw_command(state.p, state.t), dt, cfg,
                     generator=self.generator)  # fmt: skip
        scenes = self.scenes.moved(dt)
        contacts = self.launcher.swept_contacts(p_prev, state.p, scenes, dt, self.drone_radius)  # (B, K)
        new = contacts & (self.launcher.throws != self._counted)  # a throw counts once, at its first contact
        self.throws_hit = self.throws_hit + new.sum(1)
        self._counted = torch.where(new, self.launcher.throws, self._counted)
        state = resolve_collisions(state, scenes, self.drone_radius, iterations=1)
        hit = state.in_collision | contacts.any(1)
        state = replace(state, collision_time=ct_prev + dt * hit, in_collision=hit)
        aim, aim_v = self.aim(state)
        scenes, self.launcher = self.launcher.update(scenes, state.t, aim, aim_v)
        near = nearest_obstacle(state.p[:, None], scenes)
        self.state, self.scenes = state, scenes
        self.step_count += 1
        return StepRecord(
            p=state.p, v=state.v, a=state.a, yaw=state.yaw, goal=self.goal(state.t), subject=self.subject(state.t),
            dt=dt, hit=hit, clearance=near.distance[:, 0].clamp(max=1e3), normal=near.normal[:, 0],
            obstacle_velocity=near.velocity[:, 0], obstacles=self.launcher.centres(scenes),
        )  # fmt: skip

    @property
    def done(self) -> bool:
        return self.step_count >= self.steps
