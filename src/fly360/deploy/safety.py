"""Failsafes between the policy and the flight controller: deadlines, speed/acceleration clamps, geofence, gate.

Order of the command filter (:class:`CommandFilter`): speed clamp -> acceleration (slew) clamp -> geofence cut
-> speed clamp again (a fence correction never exceeds the speed limit). The fence comes after the slew limit
so that it always holds, at the price of a velocity step when it bites. Holds (zero velocity on a stale
input or at shutdown) bypass the slew limit: stopping is never delayed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fly360.deploy.mavlink import Autopilot, Telemetry
from fly360.errors import Fly360Error, require_number


@dataclass(frozen=True)
class Limits:
    max_speed: float = 3.0  # m/s, norm of the commanded velocity
    max_accel: float = 4.0  # m/s^2, change of the commanded velocity per second

    def __post_init__(self) -> None:
        for name in ("max_speed", "max_accel"):
            require_number(getattr(self, name), f"--{name.replace('_', '-')}", positive=True)


@dataclass(frozen=True)
class Deadlines:
    """Ages (s) beyond which an input counts as stale."""

    frame: float = 0.3  # panorama: no new frame for this long -> hold
    state: float = 0.3  # LOCAL_POSITION_NED / ATTITUDE -> hold
    heartbeat: float = 3.0  # no heartbeat -> stop sending (the link or the vehicle is gone)


def clamp_norm(v: np.ndarray, limit: float) -> tuple[np.ndarray, bool]:
    n = float(np.linalg.norm(v))
    return (v * (limit / n), True) if n > limit else (v, False)


@dataclass(frozen=True)
class Box:
    """Axis-aligned world box ``[lo, hi]`` (ENU metres)."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]

    def contains(self, p: np.ndarray) -> bool:
        return bool(np.all(p >= np.asarray(self.lo)) and np.all(p <= np.asarray(self.hi)))

    def cut(self, p: np.ndarray, v: np.ndarray, horizon: float) -> np.ndarray:
        """Per axis, keep ``p + v horizon`` inside (outside: only motion back in survives)."""
        lo = (np.asarray(self.lo) - p) / horizon
        hi = (np.asarray(self.hi) - p) / horizon
        return np.clip(v, np.minimum(lo, 0.0), np.maximum(hi, 0.0))


@dataclass(frozen=True)
class Cylinder:
    """Vertical cylinder: horizontal ``radius`` around ``(cx, cy)``, heights ``[z_min, z_max]`` (ENU metres)."""

    cx: float
    cy: float
    radius: float
    z_min: float
    z_max: float

    def contains(self, p: np.ndarray) -> bool:
        return bool(math.hypot(p[0] - self.cx, p[1] - self.cy) <= self.radius and self.z_min <= p[2] <= self.z_max)

    def cut(self, p: np.ndarray, v: np.ndarray, horizon: float) -> np.ndarray:
        """Remove the outward radial velocity that would carry ``p + v horizon`` past the wall; clip height."""
        v = v.copy()
        d = np.array([p[0] - self.cx, p[1] - self.cy])
        r = float(np.linalg.norm(d))
        if r > 1e-9:
            n = d / r
            outward = float(v[:2] @ n)
            cap = max((self.radius - r) / horizon, 0.0)  # outside the wall: no outward motion at all
            if outward > cap:
                v[:2] -= (outward - cap) * n
        lo, hi = (self.z_min - p[2]) / horizon, (self.z_max - p[2]) / horizon
        v[2] = min(max(v[2], min(lo, 0.0)), max(hi, 0.0))
        return v


Geofence = Box | Cylinder


def parse_geofence(text: str | None) -> Geofence | None:
    """``box:XMIN,XMAX,YMIN,YMAX,ZMIN,ZMAX`` or ``cylinder:CX,CY,RADIUS,ZMIN,ZMAX`` (world ENU metres)."""
    if not text:
        return None
    kind, _, rest = text.partition(":")
    try:
        vals = [float(x) for x in rest.split(",")]
    except ValueError:
        vals = []
    if kind == "box" and len(vals) == 6 and all(map(math.isfinite, vals)):
        x0, x1, y0, y1, z0, z1 = vals
        if x0 < x1 and y0 < y1 and z0 < z1:
            return Box((x0, y0, z0), (x1, y1, z1))
    if kind == "cylinder" and len(vals) == 5 and all(map(math.isfinite, vals)):
        cx, cy, r, z0, z1 = vals
        if r > 0 and z0 < z1:
            return Cylinder(cx, cy, r, z0, z1)
    raise Fly360Error(
        f"--geofence {text!r}: expected box:XMIN,XMAX,YMIN,YMAX,ZMIN,ZMAX or cylinder:CX,CY,RADIUS,ZMIN,ZMAX "
        "(world ENU metres, min < max, radius > 0)"
    )


class CommandFilter:
    """Speed clamp, acceleration clamp and geofence on world-frame velocity commands (stateful: the last one)."""

    def __init__(self, limits: Limits, fence: Geofence | None = None, horizon: float = 1.0) -> None:
        if not horizon > 0:
            raise Fly360Error(f"geofence horizon must be positive, got {horizon}")
        self.limits, self.fence, self.horizon = limits, fence, horizon
        self.last: np.ndarray | None = None

    def reset(self, v: np.ndarray | None = None) -> None:
        """Forget the last command (or set it, e.g. to zero after a hold)."""
        self.last = None if v is None else np.asarray(v, np.float64).copy()

    def apply(self, v_world: np.ndarray, p_world: np.ndarray, dt: float) -> tuple[np.ndarray, list[str]]:
        """The command to send and the names of the limits that changed it (``speed``, ``accel``, ``geofence``)."""
        flags: list[str] = []
        v, hit = clamp_norm(np.asarray(v_world, np.float64), self.limits.max_speed)
        if hit:
            flags.append("speed")
        if self.last is not None and dt > 0:
            dv, hit = clamp_norm(v - self.last, self.limits.max_accel * dt)
            if hit:
                v = self.last + dv
                flags.append("accel")
        if self.fence is not None:
            cut = self.fence.cut(np.asarray(p_world, np.float64), v, self.horizon)
            if not np.allclose(cut, v):
                flags.append("geofence")
                v, _ = clamp_norm(cut, self.limits.max_speed)
        self.last = v.copy()
        return v, flags


def stale_inputs(now: float, frame_at: float | None, tel: Telemetry, deadlines: Deadlines) -> list[str]:
    """Why the inputs cannot be trusted right now (empty: fresh)."""
    out = []
    if frame_at is None or now - frame_at > deadlines.frame:
        out.append("stale panorama" if frame_at is not None else "no panorama yet")
    for name, at in (("position", tel.position_at), ("attitude", tel.attitude_at)):
        if at is None or now - at > deadlines.state:
            out.append(f"stale {name}" if at is not None else f"no {name} yet")
    return out


def gate(tel: Telemetry, ap: Autopilot | None, now: float, deadlines: Deadlines) -> str | None:
    """``None`` when commands may be sent, else why not (heartbeat missing or lost, wrong mode, wrong autopilot)."""
    if tel.heartbeat_at is None:
        return "waiting for the vehicle's heartbeat (check --connect and that the autopilot streams MAVLink)"
    age = now - tel.heartbeat_at
    if age > deadlines.heartbeat:
        return f"heartbeat lost {age:.1f} s ago: not sending"
    if ap is None:
        return f"vehicle autopilot id {tel.autopilot} is neither PX4 nor ArduPilot: pass --autopilot px4|ardupilot"
    if tel.autopilot != ap.mav_autopilot:
        return f"vehicle is not {ap.name} (MAV_AUTOPILOT {tel.autopilot}): check --autopilot"
    if tel.mode != ap.mode:
        hint = " (PX4 accepts OFFBOARD only while setpoints stream: use --prime)" if ap.name == "px4" else ""
        return f"vehicle in mode {tel.mode}, waiting for {ap.mode}: switch it to {ap.mode} to hand over{hint}"
    return None
