"""Frames and rotations (docs/architecture.md, Conventions).

World frame: right-handed, z up. Body frame FLU. Attitude ``R = Rz(yaw) Ry(pitch) Rx(roll)`` maps body
vectors to world vectors. All functions are batched over leading dimensions and work on torch tensors;
angles are radians here (the CLI converts degrees).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor


def rot_x(angle: Tensor) -> Tensor:
    """Right-handed rotation about x, shape ``angle.shape + (3, 3)``."""
    c, s = torch.cos(angle), torch.sin(angle)
    one, zero = torch.ones_like(angle), torch.zeros_like(angle)
    return torch.stack([one, zero, zero, zero, c, -s, zero, s, c], -1).reshape(*angle.shape, 3, 3)


def rot_y(angle: Tensor) -> Tensor:
    """Right-handed rotation about y (positive pitch turns the nose, +x, toward -z)."""
    c, s = torch.cos(angle), torch.sin(angle)
    one, zero = torch.ones_like(angle), torch.zeros_like(angle)
    return torch.stack([c, zero, s, zero, one, zero, -s, zero, c], -1).reshape(*angle.shape, 3, 3)


def rot_z(angle: Tensor) -> Tensor:
    """Right-handed rotation about z (yaw; yaw 0 faces +x, positive yaw turns toward +y)."""
    c, s = torch.cos(angle), torch.sin(angle)
    one, zero = torch.ones_like(angle), torch.zeros_like(angle)
    return torch.stack([c, -s, zero, s, c, zero, zero, zero, one], -1).reshape(*angle.shape, 3, 3)


def rpy_to_matrix(rpy: Tensor) -> Tensor:
    """``(..., 3)`` roll, pitch, yaw in radians -> ``(..., 3, 3)`` body-to-world rotation."""
    rpy = torch.as_tensor(rpy)
    return rot_z(rpy[..., 2]) @ rot_y(rpy[..., 1]) @ rot_x(rpy[..., 0])


def matrix_to_rpy(rot: Tensor) -> Tensor:
    """Inverse of :func:`rpy_to_matrix` for pitch in (-pi/2, pi/2)."""
    pitch = torch.asin(torch.clamp(-rot[..., 2, 0], -1.0, 1.0))
    roll = torch.atan2(rot[..., 2, 1], rot[..., 2, 2])
    yaw = torch.atan2(rot[..., 1, 0], rot[..., 0, 0])
    return torch.stack([roll, pitch, yaw], -1)


def rpy_deg_matrix(roll_deg: float, pitch_deg: float, yaw_deg: float) -> np.ndarray:
    """Convenience for tools: degrees in, float64 numpy 3x3 out."""
    rpy = torch.tensor([math.radians(roll_deg), math.radians(pitch_deg), math.radians(yaw_deg)], dtype=torch.float64)
    return rpy_to_matrix(rpy).numpy()


def rotation_from_up_and_yaw(up: Tensor, yaw: Tensor) -> Tensor:
    """Attitude whose body z axis is ``up`` (unit, ``(..., 3)``) and whose heading is ``yaw``.

    This is how a multirotor's attitude follows its thrust direction: body x is the heading direction
    projected onto the plane orthogonal to ``up``.
    """
    heading = torch.stack([torch.cos(yaw), torch.sin(yaw), torch.zeros_like(yaw)], -1)
    y_axis = torch.linalg.cross(up, heading, dim=-1)
    y_axis = y_axis / torch.linalg.norm(y_axis, dim=-1, keepdim=True).clamp_min(1e-9)
    x_axis = torch.linalg.cross(y_axis, up, dim=-1)
    return torch.stack([x_axis, y_axis, up], -1)


def world_to_heading(vec: Tensor, yaw: Tensor) -> Tensor:
    """Express world vectors ``(..., 3)`` in the gravity-aligned heading frame (yaw only)."""
    c, s = torch.cos(yaw), torch.sin(yaw)
    x = c * vec[..., 0] + s * vec[..., 1]
    y = c * vec[..., 1] - s * vec[..., 0]
    return torch.stack([x, y, vec[..., 2]], -1)


def heading_to_world(vec: Tensor, yaw: Tensor) -> Tensor:
    """Inverse of :func:`world_to_heading`."""
    return world_to_heading(vec, -yaw)


def wrap_angle(angle: Tensor) -> Tensor:
    """Wrap to [-pi, pi)."""
    return torch.remainder(angle + math.pi, 2 * math.pi) - math.pi
