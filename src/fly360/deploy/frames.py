"""Frame conversions between fly360's frames and MAVLink's, written out explicitly (docs/architecture.md, Conventions).

fly360 works in a world frame ENU-like, z up (x east, y north) with body FLU (x forward, y left, z up).
MAVLink autopilots use a local NED frame (x north, y east, z down) with body FRD (x forward, y right, z down).

* ENU <-> NED swaps x and y and negates z: ``ned = (enu.y, enu.x, -enu.z)`` (the map is its own inverse).
* FLU <-> FRD negates y and z: ``frd = (flu.x, -flu.y, -flu.z)`` (its own inverse too).
* Yaw: ENU yaw turns counter-clockwise from east, NED yaw clockwise from north, so ``yaw_ned = pi/2 - yaw_enu``.
* Attitude: ``R_enu_flu = T @ R_ned_frd @ F`` with ``T`` the ENU<-NED map and ``F`` the FRD<-FLU map.

A "body-frame velocity" setpoint here means the gravity-aligned heading frame (yaw only), like PX4's
``MAV_FRAME_BODY_NED`` and ArduPilot's ``MAV_FRAME_BODY_OFFSET_NED`` velocity setpoints: heading-FLU to
heading-FRD is the same y/z negation as FLU to FRD.
"""

from __future__ import annotations

import math

import numpy as np

# ENU <- NED (and NED <- ENU: the matrix is symmetric and its own inverse).
ENU_FROM_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
# FRD <- FLU (and FLU <- FRD).
FRD_FROM_FLU = np.diag([1.0, -1.0, -1.0])


def _vec(v: np.ndarray | list[float] | tuple[float, ...]) -> np.ndarray:
    return np.asarray(v, dtype=np.float64)


def enu_to_ned(v: np.ndarray | list[float]) -> np.ndarray:
    """World ENU vectors ``(..., 3)`` (positions or velocities) in local NED."""
    return _vec(v) @ ENU_FROM_NED.T


def ned_to_enu(v: np.ndarray | list[float]) -> np.ndarray:
    """Local NED vectors ``(..., 3)`` in world ENU."""
    return _vec(v) @ ENU_FROM_NED.T  # the swap is an involution


def flu_to_frd(v: np.ndarray | list[float]) -> np.ndarray:
    """Body (or heading-frame) FLU vectors ``(..., 3)`` in FRD."""
    return _vec(v) @ FRD_FROM_FLU.T


def frd_to_flu(v: np.ndarray | list[float]) -> np.ndarray:
    """Body (or heading-frame) FRD vectors ``(..., 3)`` in FLU."""
    return _vec(v) @ FRD_FROM_FLU.T


def wrap(angle: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (float(angle) + math.pi) % (2.0 * math.pi) - math.pi


def yaw_enu_to_ned(yaw_enu: float) -> float:
    """Heading counter-clockwise from east (fly360) -> clockwise from north (MAVLink), wrapped."""
    return wrap(math.pi / 2.0 - float(yaw_enu))


def yaw_ned_to_enu(yaw_ned: float) -> float:
    """Heading clockwise from north (MAVLink) -> counter-clockwise from east (fly360), wrapped."""
    return wrap(math.pi / 2.0 - float(yaw_ned))


def euler_zyx(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """``Rz(yaw) Ry(pitch) Rx(roll)``, the aerospace Euler convention MAVLink's ATTITUDE uses (body -> local)."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))  # fmt: skip
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])  # fmt: skip


def matrix_to_euler_zyx(rot: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`euler_zyx` for pitch in (-pi/2, pi/2): ``(roll, pitch, yaw)``."""
    pitch = math.asin(max(-1.0, min(1.0, -float(rot[2, 0]))))
    return math.atan2(rot[2, 1], rot[2, 2]), pitch, math.atan2(rot[1, 0], rot[0, 0])


def attitude_ned_to_enu(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """MAVLink ATTITUDE (FRD body in NED, radians) -> fly360's body-FLU-to-world-ENU rotation ``(3, 3)``."""
    return ENU_FROM_NED @ euler_zyx(roll, pitch, yaw) @ FRD_FROM_FLU


def attitude_enu_to_ned(rot_enu_flu: np.ndarray) -> tuple[float, float, float]:
    """fly360's body-to-world rotation -> MAVLink ATTITUDE ``(roll, pitch, yaw)`` (FRD body in NED)."""
    return matrix_to_euler_zyx(ENU_FROM_NED @ np.asarray(rot_enu_flu, np.float64) @ FRD_FROM_FLU)


def heading_to_world(v_heading: np.ndarray, yaw_enu: float) -> np.ndarray:
    """Heading-frame (yaw-only) FLU vector -> world ENU."""
    c, s = math.cos(yaw_enu), math.sin(yaw_enu)
    v = _vec(v_heading)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])


def world_to_heading(v_world: np.ndarray, yaw_enu: float) -> np.ndarray:
    """World ENU vector -> heading-frame (yaw-only) FLU."""
    return heading_to_world(v_world, -yaw_enu)
