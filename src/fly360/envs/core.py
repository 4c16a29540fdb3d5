"""Gymnasium environments over the batched task simulator (one :class:`~fly360.tasks.TaskBatch` of N trials).

Observation (dict): ``depth`` -- metric depth ``(V, H, W)`` of the chosen rig (ERP 64x128 by default, in metres,
clipped to ``max_range``); ``state`` -- the policy's 10-D observation (docs/architecture.md, Policy input and
output). Action: the heading-frame velocity setpoint ``u`` (3,), m/s; the velocity estimate is the true heading
velocity, so the simulator commands ``k (u - v)``. Reward: minus the per-step training-loss terms
(``fly360.train.losses`` weights: velocity tracking, obstacle proximity and collision weighted by the approach
speed, acceleration and jerk). A trial continues after a collision (the paper's protocol), so ``terminated`` is
always False unless ``terminate_on_collision``; ``truncated`` is True when the episode's time is up.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv

from fly360.cameras import make_rig
from fly360.render import render
from fly360.sim import OBSERVATION_SIZE, camera_pose
from fly360.sim.views import heading_velocity, target_velocity
from fly360.tasks import TaskBatch, TaskSpec
from fly360.train.losses import LossWeights

MAX_RANGE = 30.0


class _Core:
    """Shared by the single and the vector env: builds batches, renders, computes observations and rewards."""

    def __init__(self, task: str, num_envs: int, env: str, scene: str | None, objects: int | None,
                 speed: float | None, duration: float, rig: str, height: int, width: int,
                 margin: float, terminate_on_collision: bool,
                 offset: tuple[float, float] | None = None) -> None:  # fmt: skip
        self.spec = TaskSpec(task, env, scene, objects, speed, duration=duration, offset=offset).resolved()
        self.num_envs = num_envs
        self.rig = make_rig(rig, height, width)
        self.margin, self.terminate_on_collision = margin, terminate_on_collision
        self.weights = LossWeights()
        v, (h, w) = self.rig.num_views, self.rig.image_shape
        limit = float(self.spec.max_speed) * 2.0
        self.observation_space = spaces.Dict({
            "depth": spaces.Box(0.0, MAX_RANGE, (v, h, w), np.float32),
            "state": spaces.Box(-np.inf, np.inf, (OBSERVATION_SIZE,), np.float32),
        })  # fmt: skip
        self.action_space = spaces.Box(-limit, limit, (3,), np.float32)
        self.batch: TaskBatch | None = None

    def reset(self, seed: int) -> dict[str, np.ndarray]:
        self.batch = TaskBatch(self.spec, self.num_envs, seed)
        self.prev_a = self.batch.state.a
        return self.observe()

    def observe(self) -> dict[str, np.ndarray]:
        sit = self.batch.situation()
        pos, rot = camera_pose(sit.state)
        depth = render(sit.scenes, self.rig, pos, rot, MAX_RANGE).depth
        return {"depth": depth.numpy().astype(np.float32), "state": sit.observation().numpy().astype(np.float32)}

    def step(self, action: np.ndarray) -> tuple[dict, np.ndarray, np.ndarray, np.ndarray, dict]:
        b = self.batch
        u = torch.as_tensor(np.asarray(action, np.float32)).reshape(self.num_envs, 3)
        u = u.clamp(float(self.action_space.low[0]), float(self.action_space.high[0]))
        state = b.state
        v_target = target_velocity(state, b.goal(state.t), b.max_speed)
        rec = b.advance(u, heading_velocity(state))
        w = self.weights
        d = rec.clearance - b.drone_radius - self.margin
        v_to = torch.relu(-((rec.v - rec.obstacle_velocity) * rec.normal).sum(-1)).clamp_min(w.min_approach_speed)
        jerk = (rec.a - self.prev_a) / rec.dt[:, None]
        self.prev_a = rec.a
        terms = {
            "tracking": w.tracking * F.smooth_l1_loss(rec.v, v_target, reduction="none").sum(-1),
            "avoid": w.avoid * torch.relu(1.0 - d).square() * v_to,
            "collide": w.collide * F.softplus(-w.collide_sharpness * d) * v_to,
            "acceleration": w.acceleration * rec.a.square().sum(-1),
            "jerk": w.jerk * jerk.square().sum(-1),
        }
        reward = -sum(terms.values())
        terminated = rec.hit.numpy() if self.terminate_on_collision else np.zeros(self.num_envs, bool)
        truncated = np.full(self.num_envs, b.done)
        info = {"collision": rec.hit.numpy(), "collision_time": b.state.collision_time.numpy(),
                "clearance": (rec.clearance - b.drone_radius).numpy(),
                **{f"reward_{k}": -v.numpy() for k, v in terms.items()}}  # fmt: skip
        return self.observe(), reward.numpy().astype(np.float64), terminated, truncated, info


class Fly360Env(gym.Env):
    """One trial of a task (``Fly360Hover-v0``, ``Fly360Follow-v0``, ``Fly360Film-v0``)."""

    metadata = {"render_modes": []}

    def __init__(self, task: str = "hover", env: str = "park", scene: str | None = None, objects: int | None = None,
                 speed: float | None = None, duration: float = 120.0, rig: str = "erp", height: int = 64,
                 width: int = 128, margin: float = 0.2, terminate_on_collision: bool = False,
                 offset: tuple[float, float] | None = None) -> None:  # fmt: skip
        """``offset``: follow only, the goal's (forward, left) metres in the target's heading frame (5, 0)."""
        self.core = _Core(task, 1, env, scene, objects, speed, duration, rig, height, width, margin,
                          terminate_on_collision, offset)  # fmt: skip
        self.observation_space = self.core.observation_space
        self.action_space = self.core.action_space

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        obs = self.core.reset(int(self.np_random.integers(0, 2**31 - 1)))
        return {k: v[0] for k, v in obs.items()}, {"world_seed": self.core.batch.world_seeds[0]}

    def step(self, action: np.ndarray) -> tuple[dict, float, bool, bool, dict]:
        obs, reward, term, trunc, info = self.core.step(np.asarray(action)[None])
        return ({k: v[0] for k, v in obs.items()}, float(reward[0]), bool(term[0]), bool(trunc[0]),
                {k: v[0] for k, v in info.items()})  # fmt: skip


class Fly360VectorEnv(VectorEnv):
    """N trials stepped as one batch by the batched simulator (``gymnasium.make_vec(..., vectorization_mode=
    "vector_entry_point")``). Every trial has the same step count, so all truncate together; the next
    ``step`` then starts fresh episodes (``AutoresetMode.NEXT_STEP``), returning zero reward."""

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 4, task: str = "hover", **kwargs: Any) -> None:
        keys = ("env", "scene", "objects", "speed", "duration", "rig", "height", "width", "margin",
                "terminate_on_collision", "offset")  # fmt: skip
        defaults = dict(env="park", scene=None, objects=None, speed=None, duration=120.0, rig="erp", height=64,
                        width=128, margin=0.2, terminate_on_collision=False, offset=None)  # fmt: skip
        unknown = set(kwargs) - set(keys)
        if unknown:
            raise TypeError(f"Fly360VectorEnv got unknown options {sorted(unknown)}")
        opts = {**defaults, **kwargs}
        self.core = _Core(task, num_envs, *(opts[k] for k in keys))
        self.num_envs = num_envs
        self.single_observation_space = self.core.observation_space
        self.single_action_space = self.core.action_space
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)
        self._needs_reset = False
        self._rng = np.random.default_rng()

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._needs_reset = False
        return self.core.reset(int(self._rng.integers(0, 2**31 - 1))), {}

    def step(self, actions: np.ndarray) -> tuple[dict, np.ndarray, np.ndarray, np.ndarray, dict]:
        if self._needs_reset:
            obs, info = self.reset()
            z = np.zeros(self.num_envs, bool)
            return obs, np.zeros(self.num_envs), z, z.copy(), info
        obs, reward, term, trunc, info = self.core.step(actions)
        self._needs_reset = bool(trunc.any() or term.all())
        return obs, reward, term, trunc, info
