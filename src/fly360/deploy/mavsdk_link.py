"""Optional MAVSDK sender (``pip install 'fly360[mavsdk]'``): the same link interface as :class:`MavlinkLink`.

MAVSDK speaks to PX4 (its offboard plugin); commands go out as ``VelocityNedYaw`` (world NED velocity and an
absolute NED yaw in degrees), converted here from the runtime's heading-frame FLU velocity. MAVSDK's asyncio
API runs on a private event loop in a background thread. Telemetry keeps the runtime's meaning: a flight-mode
update counts as a heartbeat (MAVSDK reports modes only while it hears the vehicle).
"""

from __future__ import annotations

import asyncio
import math
import threading
import time
from dataclasses import replace

import numpy as np

from fly360.deploy.frames import (
    attitude_ned_to_enu,
    enu_to_ned,
    heading_to_world,
    ned_to_enu,
    yaw_enu_to_ned,
    yaw_ned_to_enu,
)
from fly360.deploy.mavlink import Autopilot, Setpoint, Telemetry, _mavutil
from fly360.errors import Fly360Error


def _mavsdk():
    try:
        import mavsdk
    except ImportError:
        raise Fly360Error(
            "the MAVSDK backend needs the mavsdk package: pip install 'fly360[mavsdk]' (or drop --mavsdk to use "
            "pymavlink, the default)"
        ) from None
    return mavsdk


class MavsdkLink:
    def __init__(self, url: str) -> None:
        mavsdk = _mavsdk()
        self.url = url.replace("udpin:", "udp://") if url.startswith("udpin:") else url
        self._tel = Telemetry()
        self._lock = threading.Lock()
        self._loop = asyncio.new_event_loop()
        self._drone = mavsdk.System()
        self._offboard_started = False
        threading.Thread(target=self._loop.run_forever, name="mavsdk", daemon=True).start()
        self._call(self._drone.connect(system_address=self.url), timeout=10.0)
        for coro in (self._modes(), self._positions(), self._attitudes()):
            asyncio.run_coroutine_threadsafe(coro, self._loop)

    def _call(self, coro, timeout: float = 2.0):
        return asyncio.run_coroutine_threadsafe(coro, self._loop).result(timeout)

    def _update(self, **changes) -> None:
        with self._lock:
            self._tel = replace(self._tel, received=self._tel.received + 1, **changes)

    async def _modes(self) -> None:
        px4 = _mavutil().mavlink.MAV_AUTOPILOT_PX4
        async for mode in self._drone.telemetry.flight_mode():
            self._update(heartbeat_at=time.monotonic(), autopilot=px4, mode=str(mode.name), system=1, component=1)

    async def _positions(self) -> None:
        async for pv in self._drone.telemetry.position_velocity_ned():
            p, v = pv.position, pv.velocity
            self._update(position_at=time.monotonic(), p=ned_to_enu([p.north_m, p.east_m, p.down_m]),
                         v=ned_to_enu([v.north_m_s, v.east_m_s, v.down_m_s]))  # fmt: skip

    async def _attitudes(self) -> None:
        async for a in self._drone.telemetry.attitude_euler():
            r, p, y = (math.radians(x) for x in (a.roll_deg, a.pitch_deg, a.yaw_deg))
            self._update(attitude_at=time.monotonic(), rotation=attitude_ned_to_enu(r, p, y), yaw=yaw_ned_to_enu(y))

    def telemetry(self) -> Telemetry:
        with self._lock:
            return self._tel

    def send_velocity(self, v_heading_flu: np.ndarray, yaw_cmd_enu: float | None, ap: Autopilot) -> Setpoint:
        from mavsdk.offboard import VelocityNedYaw

        ned = enu_to_ned(heading_to_world(v_heading_flu, self.telemetry().yaw))
        yaw = yaw_enu_to_ned(self.telemetry().yaw if yaw_cmd_enu is None else yaw_cmd_enu)  # no yaw mask in MAVSDK
        self._call(self._drone.offboard.set_velocity_ned(VelocityNedYaw(*map(float, ned), math.degrees(yaw))))
        if not self._offboard_started:  # MAVSDK needs a setpoint before start(); start() switches to OFFBOARD
            self._call(self._drone.offboard.start())
            self._offboard_started = True
        return Setpoint(_mavutil().mavlink.MAV_FRAME_LOCAL_NED, *map(float, ned), yaw)

    def send_hold(self, ap: Autopilot) -> Setpoint:
        return self.send_velocity(np.zeros(3), None, ap)

    def close(self) -> None:
        self._loop.call_soon_threadsafe(self._loop.stop)
