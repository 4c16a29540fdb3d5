"""The MAVLink side of the companion computer: telemetry in, body-frame velocity + yaw setpoints out (pymavlink).

Which message and frame (checked against both autopilots' receivers):

* PX4 offboard: ``SET_POSITION_TARGET_LOCAL_NED`` with ``MAV_FRAME_BODY_NED``. PX4 rotates the velocity by the
  vehicle's current yaw only (a heading-frame FRD velocity, z down) and reads ``yaw`` as an absolute NED heading.
* ArduPilot (Copter) guided: the same message with ``MAV_FRAME_BODY_OFFSET_NED``. ArduPilot rotates the velocity
  by the current heading too, but reads ``yaw`` *relative* to the current heading in the body frames, so the
  link sends ``yaw_cmd - yaw_now`` (both NED) there.

Position, acceleration and yaw-rate fields are masked out; velocity and yaw are used. A receive thread keeps
the latest HEARTBEAT (mode, armed), LOCAL_POSITION_NED and ATTITUDE with their arrival times
(``time.monotonic``); non-finite or garbled packets are counted and dropped, never raised.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field, replace

import numpy as np

from fly360.deploy.frames import attitude_ned_to_enu, flu_to_frd, ned_to_enu, wrap, yaw_enu_to_ned, yaw_ned_to_enu
from fly360.errors import Fly360Error

# type_mask: ignore position (1|2|4), acceleration (64|128|256) and yaw rate (2048); use velocity and yaw.
VELOCITY_YAW_MASK = 1 | 2 | 4 | 64 | 128 | 256 | 2048
IGNORE_YAW = 1024  # holds leave the heading to the autopilot (it keeps the current one)


def _mavutil():
    from pymavlink import mavutil  # a core dependency; imported here so `fly360 --help` stays fast

    return mavutil


@dataclass(frozen=True)
class Autopilot:
    """How one autopilot family is commanded: its MAV_AUTOPILOT id, the mode it must be in, the setpoint frame."""

    name: str
    mav_autopilot: int
    mode: str
    frame: int
    yaw_relative: bool


def autopilots() -> dict[str, Autopilot]:
    m = _mavutil().mavlink
    return {
        "px4": Autopilot("px4", m.MAV_AUTOPILOT_PX4, "OFFBOARD", m.MAV_FRAME_BODY_NED, False),
        "ardupilot": Autopilot("ardupilot", m.MAV_AUTOPILOT_ARDUPILOTMEGA, "GUIDED", m.MAV_FRAME_BODY_OFFSET_NED, True),
    }


def autopilot_by_name(name: str) -> Autopilot:
    table = autopilots()
    if name not in table:
        raise Fly360Error(f"unknown autopilot {name!r}; expected one of {', '.join(table)} (or 'auto')")
    return table[name]


def autopilot_by_id(mav_autopilot: int) -> Autopilot | None:
    return next((a for a in autopilots().values() if a.mav_autopilot == mav_autopilot), None)


@dataclass(frozen=True)
class Telemetry:
    """The vehicle as last heard, in fly360's frames (world ENU, body FLU). ``*_at`` are ``time.monotonic()``."""

    heartbeat_at: float | None = None
    autopilot: int | None = None
    mode: str | None = None
    armed: bool = False
    system: int | None = None
    component: int | None = None
    position_at: float | None = None
    p: np.ndarray = field(default_factory=lambda: np.zeros(3))  # world ENU, m
    v: np.ndarray = field(default_factory=lambda: np.zeros(3))  # world ENU, m/s
    attitude_at: float | None = None
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))  # body FLU -> world ENU
    yaw: float = 0.0  # ENU heading, rad
    received: int = 0  # MAVLink messages accepted
    rejected: int = 0  # garbled packets and messages with non-finite fields

    @property
    def up(self) -> np.ndarray:
        """Body z (thrust direction) in world ENU."""
        return self.rotation[:, 2].copy()


@dataclass(frozen=True)
class Setpoint:
    """One SET_POSITION_TARGET_LOCAL_NED as sent (for the log)."""

    frame: int
    vx: float
    vy: float
    vz: float
    yaw: float | None  # NED (absolute, or relative for ArduPilot); None: yaw masked out

    @property
    def type_mask(self) -> int:
        return VELOCITY_YAW_MASK | (IGNORE_YAW if self.yaw is None else 0)

    def to_dict(self) -> dict:
        return {"frame": self.frame, "v_frd": [self.vx, self.vy, self.vz], "yaw_ned": self.yaw}


def setpoint_fields(v_heading_flu: np.ndarray, yaw_cmd_enu: float | None, yaw_now_enu: float,
                    ap: Autopilot) -> Setpoint:  # fmt: skip
    """The numbers that go into the message: heading-FLU velocity -> heading-FRD, ENU yaw -> NED (maybe relative).

    ``yaw_cmd_enu=None`` masks the yaw out (the autopilot keeps its heading)."""
    v = flu_to_frd(v_heading_flu)
    yaw = None
    if yaw_cmd_enu is not None:
        yaw = yaw_enu_to_ned(yaw_cmd_enu)
        if ap.yaw_relative:
            yaw = wrap(yaw - yaw_enu_to_ned(yaw_now_enu))
    return Setpoint(ap.frame, float(v[0]), float(v[1]), float(v[2]), yaw)


def _finite(*values: float) -> bool:
    return all(math.isfinite(float(x)) for x in values)


class MavlinkLink:
    """A pymavlink connection to one vehicle with a receive thread and setpoint sending.

    ``url`` is any pymavlink connection string: ``udpin:0.0.0.0:14550`` (listen where the autopilot or a
    router sends, the default), ``udpout:HOST:PORT``, ``tcp:HOST:PORT``, ``/dev/ttyACM0`` (serial, with ``baud``).
    The link locks onto the first vehicle whose heartbeat it hears (or ``target_system``) and ignores others.
    It sends its own heartbeat at 1 Hz as an onboard controller so that UDP peers learn its address.
    """

    def __init__(self, url: str, *, baud: int = 57600, target_system: int | None = None,
                 source_system: int = 1, source_component: int | None = None) -> None:  # fmt: skip
        mavutil = _mavutil()
        m = mavutil.mavlink
        comp = m.MAV_COMP_ID_ONBOARD_COMPUTER if source_component is None else source_component
        try:
            self.conn = mavutil.mavlink_connection(url, baud=baud, source_system=source_system,
                                                   source_component=comp, autoreconnect=True)  # fmt: skip
        except Exception as exc:  # pymavlink raises bare OSError/ValueError subclasses per transport
            raise Fly360Error(f"cannot open MAVLink connection {url!r}: {exc}") from None
        self.conn.mav.robust_parsing = True  # garbled bytes become BAD_DATA messages instead of exceptions
        self.url, self.target_system = url, target_system
        self._lock = threading.Lock()
        self._send_lock = threading.Lock()  # the rx thread sends heartbeats; message sequence numbers are shared
        self._tel = Telemetry()
        self._stop = threading.Event()
        self._boot = time.monotonic()
        self._last_heartbeat_sent = -math.inf
        self._thread = threading.Thread(target=self._receive, name="mavlink-rx", daemon=True)
        self._thread.start()

    # --- receive ---------------------------------------------------------------------------------------
    def telemetry(self) -> Telemetry:
        with self._lock:
            return self._tel

    def _update(self, **changes) -> None:
        with self._lock:
            self._tel = replace(self._tel, **changes)

    def _reject(self) -> None:
        with self._lock:
            self._tel = replace(self._tel, rejected=self._tel.rejected + 1)

    def _receive(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.05)
                self.send_heartbeat_if_due()
            except Exception:  # a transport hiccup or undecodable packet: count it, keep listening
                self._reject()
                time.sleep(0.01)
                continue
            if msg is not None:
                try:
                    self._handle(msg)
                except Exception:
                    self._reject()

    def _handle(self, msg) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self._reject()
            return
        m = _mavutil().mavlink
        now = time.monotonic()
        tel = self.telemetry()
        src = msg.get_srcSystem()
        if kind == "HEARTBEAT":
            if msg.type == m.MAV_TYPE_GCS or msg.autopilot == m.MAV_AUTOPILOT_INVALID:
                return  # another companion or ground station
            if self.target_system is not None and src != self.target_system:
                return
            if tel.system is not None and src != tel.system:
                return
            self._update(heartbeat_at=now, autopilot=int(msg.autopilot), mode=_mavutil().mode_string_v10(msg),
                         armed=bool(msg.base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED), system=src,
                         component=msg.get_srcComponent(), received=tel.received + 1)  # fmt: skip
            return
        if tel.system is None or src != tel.system:
            return
        if kind == "LOCAL_POSITION_NED":
            if not _finite(msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz):
                self._reject()
                return
            self._update(position_at=now, p=ned_to_enu([msg.x, msg.y, msg.z]),
                         v=ned_to_enu([msg.vx, msg.vy, msg.vz]), received=tel.received + 1)  # fmt: skip
        elif kind == "ATTITUDE":
            if not _finite(msg.roll, msg.pitch, msg.yaw):
                self._reject()
                return
            self._update(attitude_at=now, rotation=attitude_ned_to_enu(msg.roll, msg.pitch, msg.yaw),
                         yaw=yaw_ned_to_enu(msg.yaw), received=tel.received + 1)  # fmt: skip

    # --- send ------------------------------------------------------------------------------------------
    def _boot_ms(self) -> int:
        return int((time.monotonic() - self._boot) * 1000) & 0xFFFFFFFF

    def send_heartbeat_if_due(self, period: float = 1.0) -> None:
        now = time.monotonic()
        if now - self._last_heartbeat_sent < period:
            return
        self._last_heartbeat_sent = now
        m = _mavutil().mavlink
        try:
            with self._send_lock:
                self.conn.mav.heartbeat_send(m.MAV_TYPE_ONBOARD_CONTROLLER, m.MAV_AUTOPILOT_INVALID, 0, 0,
                                             m.MAV_STATE_ACTIVE)  # fmt: skip
        except OSError:
            pass  # udpin with no peer yet: nothing to send to

    def send_velocity(self, v_heading_flu: np.ndarray, yaw_cmd_enu: float | None, ap: Autopilot) -> Setpoint:
        """Send a heading-frame FLU velocity (m/s) and an ENU yaw (rad, None: keep heading) as one setpoint."""
        tel = self.telemetry()
        sp = setpoint_fields(np.asarray(v_heading_flu, np.float64), yaw_cmd_enu, tel.yaw, ap)
        with self._send_lock:
            self.conn.mav.set_position_target_local_ned_send(
                self._boot_ms(), tel.system or 1, tel.component or 1, sp.frame, sp.type_mask,
                0.0, 0.0, 0.0, sp.vx, sp.vy, sp.vz, 0.0, 0.0, 0.0, sp.yaw or 0.0, 0.0,
            )  # fmt: skip
        return sp

    def send_hold(self, ap: Autopilot) -> Setpoint:
        """Zero velocity; the yaw is masked out, so the autopilot keeps its heading (known attitude or not)."""
        return self.send_velocity(np.zeros(3), None, ap)

    @property
    def local_port(self) -> int | None:
        """The UDP port this link listens on (``udpin:...:0`` binds an ephemeral one), else None."""
        sock = getattr(self.conn, "port", None)
        try:
            return int(sock.getsockname()[1]) if sock is not None else None
        except (OSError, AttributeError, TypeError):
            return None

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        try:
            self.conn.close()
        except Exception:
            pass
