"""What the policy, the trainer and the renderer read off a :class:`DroneState`, and the :class:`Situation` a
controller decides on."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from fly360.geometry import rotation_from_up_and_yaw, world_to_heading
from fly360.scene.primitives import SceneBatch
from fly360.sim.state import DroneState

OBSERVATION_SIZE = 10


def up_vector(state: DroneState) -> Tensor:
    """``(B, 3)`` world-frame body up: the direction of the filtered thrust ((0, 0, 1) when it vanishes)."""
    norm = torch.linalg.norm(state.thrust, dim=-1, keepdim=True)
    fallback = torch.zeros_like(state.thrust)
    fallback[:, 2] = 1.0
    return torch.where(norm > 1e-6, state.thrust / norm.clamp_min(1e-6), fallback)


def attitude(state: DroneState) -> Tensor:
    """``(B, 3, 3)`` body-to-world rotation: body z along the thrust, heading ``state.yaw``."""
    return rotation_from_up_and_yaw(up_vector(state), state.yaw)


def heading_velocity(state: DroneState) -> Tensor:
    """``(B, 3)`` velocity in the gravity-aligned heading frame (the meaning of "body-frame" velocity)."""
    return world_to_heading(state.v, state.yaw)


def target_velocity(state: DroneState, goal: Tensor, max_speed: Tensor | float) -> Tensor:
    """``(B, 3)`` world-frame ``goal - p`` with its norm clipped to ``max_speed`` (scalar or ``(B,)``)."""
    offset = goal - state.p
    dist = torch.linalg.norm(offset, dim=-1, keepdim=True)
    max_speed = torch.as_tensor(max_speed, dtype=offset.dtype, device=offset.device).reshape(-1, 1)
    return offset * torch.clamp(max_speed / dist.clamp_min(1e-9), max=1.0)


def observation(state: DroneState, goal: Tensor, max_speed: Tensor | float, radius: Tensor | float) -> Tensor:
    """The policy's 10-D input (docs/architecture.md, Policy input and output), everything in the heading frame.

    ``[target velocity (3), velocity (3), up vector (3), safety radius (1)]``; the up vector is the
    body z axis expressed in the heading frame, i.e. the tilt, independent of yaw.
    """
    b = state.batch_size
    radius = torch.as_tensor(radius, dtype=state.p.dtype, device=state.p.device).expand(b)
    world = torch.stack([target_velocity(state, goal, max_speed), state.v, up_vector(state)], 1)  # (B, 3, 3)
    return torch.cat([world_to_heading(world, state.yaw[:, None]).reshape(b, 9), radius[:, None]], -1)


def camera_pose(state: DroneState) -> tuple[Tensor, Tensor]:
    """``(position (B, 3), body-to-world rotation (B, 3, 3))`` for the renderer (not differentiated)."""
    return state.p.detach(), attitude(state).detach()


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
