"""Controllers: what turns the drone's situation into a velocity command, for training, benchmark and flight.

A controller gets a :class:`Situation` (drone state, world, goal, limits) and returns heading-frame
``(u, v_hat)`` (design section 5): the simulator then commands ``k (u - v_hat)``. The learned policies are
wrapped by :class:`PolicyController`, which renders the policy's own camera rig, encodes the depth and keeps
the recurrent state; privileged reference controllers (benchmark) implement the same interface.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import torch
from torch import Tensor

from fly360.geometry import world_to_heading
from fly360.policies import Policy, State, encode_depth
from fly360.render import render
from fly360.scene.primitives import SceneBatch
from fly360.sim import DroneState, camera_pose, heading_velocity, observation
from fly360.sim.views import target_velocity


@dataclass(frozen=True)
class Situation:
    """Everything a controller may look at for one step of B environments."""

    state: DroneState
    scenes: SceneBatch  # obstacles at the current instant
    goal: Tensor  # (B, 3) world position to fly toward / hold
    max_speed: Tensor  # (B,) m/s, clip of the target velocity
    safety_radius: Tensor  # (B,) m, the r of the observation

    def observation(self) -> Tensor:
        """The 10-D policy observation."""
        return observation(self.state, self.goal, self.max_speed, self.safety_radius)


class Controller(Protocol):
    def reset(self, batch_size: int, done: Tensor | None = None) -> None:
        """Start new episodes (all of them, or those where ``done`` is true)."""

    def act(self, situation: Situation) -> tuple[Tensor, Tensor]:
        """Heading-frame ``(u, v_hat)``, each ``(B, 3)``."""


@dataclass
class RenderSettings:
    max_range: float = 30.0  # beyond the encoding's 24 m clamp, so far obstacles read as "far"
    depth_noise: float = 0.0  # std of N(0, .) added to the encoded depth (0.02 in training)
    backend: str = "cpu"


class PolicyController:
    """A policy network in closed loop: render its rig at the drone's pose, encode, step the network."""

    def __init__(
        self, policy: Policy, settings: RenderSettings | None = None, generator: torch.Generator | None = None
    ) -> None:
        self.policy = policy
        self.settings = settings or RenderSettings()
        self.rig = policy.spec.make_rig()
        self.generator = generator
        self.hidden: State | None = None
        self.last_depth: Tensor | None = None  # (B, V, H, W) metres, for logging and videos

    def reset(self, batch_size: int, done: Tensor | None = None) -> None:
        if done is None or self.hidden is None:
            p = next(self.policy.parameters())
            self.hidden = self.policy.initial_state(batch_size, p.device, p.dtype)
        else:
            self.hidden = Policy.reset(self.hidden, done)

    def detach_state(self) -> None:
        """Cut the recurrent state from the graph (truncated back-propagation through time)."""
        if self.hidden is not None:
            self.hidden = tuple(h.detach() for h in self.hidden)

    def perceive(self, situation: Situation) -> Tensor:
        """Metric depth ``(B, V, H, W)`` of the policy's rig at the drone's current pose."""
        position, rotation = camera_pose(situation.state)
        s = self.settings
        return render(situation.scenes, self.rig, position, rotation, s.max_range, backend=s.backend).depth

    def act(self, situation: Situation, depth: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """One decision; ``depth`` (metres) may come from another source (perception backend, real camera)."""
        if self.hidden is None:
            self.reset(situation.state.batch_size)
        depth = self.perceive(situation) if depth is None else depth
        self.last_depth = depth.detach()
        p = next(self.policy.parameters())
        x = encode_depth(depth.to(p.device, p.dtype), self.settings.depth_noise, self.generator)
        obs = situation.observation().to(p.device, p.dtype)
        out, self.hidden = self.policy(x, obs, self.hidden)
        out = out.to(situation.state.p.dtype)
        return out[:, :3], out[:, 3:]


class GoalTracker:
    """``no-avoid`` reference: flies the target velocity toward the goal, blind to obstacles."""

    def reset(self, batch_size: int, done: Tensor | None = None) -> None:
        pass

    def act(self, situation: Situation) -> tuple[Tensor, Tensor]:
        s = situation.state
        u = world_to_heading(target_velocity(s, situation.goal, situation.max_speed), s.yaw)
        return u, heading_velocity(s)
