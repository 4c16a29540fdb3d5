"""``fly360 sitl``: a simulated vehicle that speaks MAVLink on local UDP and streams rendered panoramas.

Behind it: fly360's drone dynamics (``fly360.sim.step``, yaw tracking), a scene (a procedural world or a
scene file), spheres thrown at the vehicle like the benchmark's hover task, and collision response. It acts
like a PX4 or ArduPilot vehicle seen from a companion computer:

* sends HEARTBEAT (autopilot id, custom mode, armed) at 2 Hz and LOCAL_POSITION_NED + ATTITUDE at
  ``telemetry_rate`` to ``udpout:HOST:PORT`` (where ``fly360 fly`` listens), and reads what comes back;
* obeys SET_POSITION_TARGET_LOCAL_NED velocity + yaw in its autopilot's body frame (PX4 ``BODY_NED``, absolute
  yaw; ArduPilot ``BODY_OFFSET_NED`` / ``BODY_NED``, yaw relative to the heading; ``LOCAL_NED`` for both) only in
  the hand-over mode (OFFBOARD / GUIDED) and only while setpoints keep coming (older than
  ``setpoint_timeout``: it holds, as both autopilots' offboard-loss failsafes do); SET_MODE and
  COMMAND_LONG DO_SET_MODE switch modes. Its velocity controller is the simulator's ``k (u - v)``;
* holds position and heading (:meth:`Sitl._hold`, against wind and thrust error) while no setpoint is live:
  at its start pose until the first setpoint, then wherever it was when they stopped or the mode changed;
* serves dual-fisheye RGB frames with the truth ERP depth on a TCP socket (``fly360.deploy.wire``);
* can stall its camera (``stalls``, or :meth:`Sitl.stall_camera`) and logs every collision.

Malformed input (garbage bytes, bad CRCs, non-finite setpoints, unknown frames) is counted and ignored.
"""

from __future__ import annotations

import json
import math
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from fly360.cameras import dual_fisheye_rig, erp_rig
from fly360.deploy import wire
from fly360.deploy.frames import (
    attitude_enu_to_ned,
    enu_to_ned,
    frd_to_flu,
    heading_to_world,
    ned_to_enu,
    wrap,
    yaw_ned_to_enu,
)
from fly360.deploy.mavlink import _mavutil, autopilot_by_name
from fly360.errors import Fly360Error
from fly360.render import render
from fly360.sim import SimConfig, attitude, heading_velocity, reset, resolve_collisions, step
from fly360.sim.launcher import Launcher, LaunchSettings

TYPE_MASK_VELOCITY = 8 | 16 | 32
TYPE_MASK_YAW = 1024
MAX_BACKLOG = 0.25  # s the simulation may lag the wall clock before it drops time
HOLD_RATE = 3.0  # rad/s, natural frequency of the position hold (critically damped, integral 0.3 HOLD_RATE^3)
HOLD_I_MAX = 3.0  # m/s^2, clamp of the hold's integral term per axis (anti-windup, e.g. while pushed by a hit)


@dataclass
class SitlConfig:
    scene: str = "park"  # a procedural env name or a scene file (.json)
    seed: int = 0
    host: str = "127.0.0.1"
    port: int = 14550  # UDP port fly360 fly listens on
    frame_port: int = 14660  # TCP port of the frame stream (0: any free port)
    autopilot: str = "px4"
    mode: str | None = None  # initial mode (default: the hand-over mode, OFFBOARD / GUIDED)
    physics_rate: float = 30.0  # Hz (the policy was trained at 15)
    telemetry_rate: float = 30.0
    camera_rate: float = 15.0
    camera_size: int = 96  # pixels per fisheye
    fisheye_fov: float = 200.0
    depth_height: int = 64  # truth ERP depth is depth_height x 2 depth_height
    max_range: float = 30.0
    objects: int = 3
    obstacle_speed: float = 2.5
    obstacle_radius: float = 0.3
    first_launch: tuple[float, float] = (1.0, 6.0)  # s, window of the first throws
    start: tuple[float, float, float] | None = None  # default: the hover task's point in this world
    stalls: list[tuple[float, float]] = field(default_factory=list)  # camera stalls (start s, duration s)
    setpoint_timeout: float = 0.5
    randomize: bool = True  # wind, drag, thrust error, disturbances (seeded)
    duration: float | None = None
    log: str | None = None  # JSON lines: collisions and a summary


def _world(cfg: SitlConfig):
    """The static scene and the hover point (a free point of the world) for the vehicle's start."""
    import zlib

    from fly360.tasks import hover
    from fly360.tasks.placement import FreeSpace
    from fly360.tasks.spec import ENVS, TaskSpec, world

    path = Path(cfg.scene)
    if cfg.scene not in ENVS and not path.suffix == ".json":
        raise Fly360Error(f"--scene {cfg.scene!r}: expected one of {', '.join(ENVS)} or a scene file (.json)")
    spec = TaskSpec("hover", scene_file=str(path) if path.suffix == ".json" else None,
                    env=cfg.scene if path.suffix != ".json" else "park")  # fmt: skip
    scene = world(spec.resolved(), cfg.seed)
    if cfg.start is not None:
        return scene, np.asarray(cfg.start, np.float64)
    rng = np.random.default_rng([cfg.seed, zlib.crc32(b"sitl")])
    return scene, hover.layout(FreeSpace(scene), rng).path[0]


class Sitl:
    """The simulated vehicle; :meth:`start` runs it in a thread, :meth:`run` in the calling one."""

    def __init__(self, cfg: SitlConfig) -> None:
        from fly360.scene.primitives import SceneBatch

        self.cfg = cfg
        self.ap = autopilot_by_name(cfg.autopilot)
        m = _mavutil().mavlink
        self.m = m
        scene, start = _world(cfg)
        self.scene = scene
        self.generator = torch.Generator().manual_seed(cfg.seed)
        self.sim_cfg = SimConfig(yaw_mode="track", randomize=cfg.randomize)
        settings = LaunchSettings(cfg.objects, cfg.obstacle_radius, cfg.obstacle_speed, first=cfg.first_launch)
        self.scenes, self.launcher = Launcher.fixed(SceneBatch.from_scenes([scene]), settings, self.generator)
        p0 = torch.tensor(np.asarray(start, np.float32))[None]
        self.state = reset(p0, self.sim_cfg, generator=self.generator)
        self.start_position = np.asarray(start, np.float64)  # where the vehicle started (world ENU)
        self.mode = cfg.mode or self.ap.mode
        self.fisheye = dual_fisheye_rig(cfg.camera_size, cfg.fisheye_fov)
        self.erp = erp_rig(cfg.depth_height, 2 * cfg.depth_height)
        self.v_sp = np.zeros(3)  # world ENU velocity setpoint
        self.yaw_sp: float | None = None
        self.sp_time = -math.inf
        self._hold_p: np.ndarray | None = self.start_position.copy()  # position held while no setpoint is live
        self._hold_i = np.zeros(3)  # the hold's integral term (m/s^2, world ENU)
        self.stats = {"setpoints": 0, "rejected": 0, "bad_packets": 0, "frames": 0, "collisions": 0,
                      "collision_time": 0.0, "launches": 0, "mode_changes": 0, "dropped_s": 0.0}  # fmt: skip
        self.last_setpoint: dict | None = None
        self.received: deque[dict] = deque(maxlen=5000)  # accepted setpoints, newest last
        self.sent_positions: deque[list[float]] = deque(maxlen=5000)  # world ENU positions sent as telemetry
        self._stalled = False
        self._stop = threading.Event()
        self._lock = threading.Lock()
        if cfg.log:
            Path(cfg.log).parent.mkdir(parents=True, exist_ok=True)
        self._log = open(cfg.log, "w") if cfg.log else None  # noqa: SIM115 (closed in close())
        self.conn = _mavutil().mavlink_connection(f"udpout:{cfg.host}:{cfg.port}", source_system=1,
                                                  source_component=m.MAV_COMP_ID_AUTOPILOT1)  # fmt: skip
        self.conn.mav.robust_parsing = True
        self._server = socket.create_server((cfg.host, cfg.frame_port))
        self._server.settimeout(0.1)
        self.frame_port = self._server.getsockname()[1]
        self._clients: list[socket.socket] = []
        self._thread: threading.Thread | None = None
        self._accept_thread = threading.Thread(target=self._accept, name="sitl-frames", daemon=True)
        self._accept_thread.start()
        self.t = 0.0

    # --- public controls -------------------------------------------------------------------------------
    def start(self) -> Sitl:
        self._thread = threading.Thread(target=self.run, name="sitl", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=3.0)

    def stall_camera(self, stalled: bool = True) -> None:
        self._stalled = stalled

    def set_mode(self, name: str) -> None:
        with self._lock:
            if name != self.mode:
                self.stats["mode_changes"] += 1
            self.mode = name

    @property
    def mavlink_port(self) -> int | None:
        """The UDP port the vehicle sends from and listens on (known after its first packet)."""
        try:
            return int(self.conn.port.getsockname()[1]) or None
        except OSError:
            return None

    # --- MAVLink ---------------------------------------------------------------------------------------
    def _custom_mode(self) -> tuple[int, int]:
        m, mu = self.m, _mavutil()
        armed = m.MAV_MODE_FLAG_SAFETY_ARMED | m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.ap.name == "px4":
            base, main, sub = mu.px4_map.get(self.mode, (m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0, 0))
            return base | armed, (main << 16) | (sub << 24)
        number = {name: n for n, name in mu.mode_mapping_acm.items()}.get(self.mode, 0)
        return armed, number

    def _mode_from_custom(self, custom: int) -> str | None:
        mu = _mavutil()
        if self.ap.name == "px4":
            main, sub = (custom >> 16) & 0xFF, (custom >> 24) & 0xFF
            return next((n for n, (_, a, b) in mu.px4_map.items() if a == main and b == sub), None)
        return mu.mode_mapping_acm.get(int(custom))

    def _send_heartbeat(self) -> None:
        base, custom = self._custom_mode()
        self.conn.mav.heartbeat_send(self.m.MAV_TYPE_QUADROTOR, self.ap.mav_autopilot, base, custom,
                                     self.m.MAV_STATE_ACTIVE)  # fmt: skip

    def _send_telemetry(self) -> None:
        s = self.state
        ms = int(self.t * 1000) & 0xFFFFFFFF
        self.sent_positions.append(s.p[0].tolist())
        p, v = enu_to_ned(s.p[0].double().numpy()), enu_to_ned(s.v[0].double().numpy())
        self.conn.mav.local_position_ned_send(ms, *map(float, p), *map(float, v))
        roll, pitch, yaw = attitude_enu_to_ned(attitude(s)[0].double().numpy())
        self.conn.mav.attitude_send(ms, roll, pitch, yaw, 0.0, 0.0, 0.0)

    def _receive(self) -> None:
        for _ in range(200):  # everything queued, bounded so a flood cannot starve the physics
            try:
                msg = self.conn.recv_match(blocking=False)
            except Exception:
                self.stats["bad_packets"] += 1
                continue
            if msg is None:
                return
            try:
                self._handle(msg)
            except Exception:
                self.stats["bad_packets"] += 1

    def _handle(self, msg) -> None:
        kind, m = msg.get_type(), self.m
        if kind == "BAD_DATA":
            self.stats["bad_packets"] += 1
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._setpoint(msg)
        elif kind == "SET_MODE" and msg.target_system in (0, 1):
            name = self._mode_from_custom(msg.custom_mode)
            if name:
                self.set_mode(name)
        elif kind == "COMMAND_LONG" and msg.command == m.MAV_CMD_DO_SET_MODE and msg.target_system in (0, 1):
            # DO_SET_MODE: param2 = custom mode (PX4: main mode, param3 its sub mode)
            px4 = self.ap.name == "px4"
            custom = (int(msg.param2) << 16) | (int(msg.param3) << 24) if px4 else int(msg.param2)
            name = self._mode_from_custom(custom)
            if name:
                self.set_mode(name)

    def _setpoint(self, msg) -> None:
        m = self.m
        fields = (msg.vx, msg.vy, msg.vz, msg.yaw)
        body = (m.MAV_FRAME_BODY_NED, m.MAV_FRAME_BODY_OFFSET_NED)
        ok = msg.target_system in (0, 1) and all(math.isfinite(float(x)) for x in fields)
        ok = ok and not (msg.type_mask & TYPE_MASK_VELOCITY) and msg.coordinate_frame in (*body, m.MAV_FRAME_LOCAL_NED)
        if self.ap.name == "px4" and msg.coordinate_frame == m.MAV_FRAME_BODY_OFFSET_NED:
            ok = False  # PX4's receiver rejects this frame ("coordinate frame unsupported")
        if not ok:
            self.stats["rejected"] += 1
            return
        # Like PX4 (and ArduPilot's AHRS yaw), body frames rotate by the Euler yaw of the attitude it reports,
        # which differs from the simulator's heading at second order in the tilt.
        yaw_now = yaw_ned_to_enu(attitude_enu_to_ned(attitude(self.state)[0].double().numpy())[2])
        v = np.array([msg.vx, msg.vy, msg.vz], np.float64)
        v_world = heading_to_world(frd_to_flu(v), yaw_now) if msg.coordinate_frame in body else ned_to_enu(v)
        yaw_sp = None
        if not msg.type_mask & TYPE_MASK_YAW:
            relative = self.ap.yaw_relative and msg.coordinate_frame in body
            yaw_sp = wrap(yaw_now - msg.yaw) if relative else yaw_ned_to_enu(msg.yaw)
        self.v_sp, self.yaw_sp, self.sp_time = v_world, yaw_sp, time.monotonic()
        self.stats["setpoints"] += 1
        self.last_setpoint = {"frame": int(msg.coordinate_frame), "v_world": v_world.tolist(), "yaw": yaw_sp,
                              "raw": [float(x) for x in fields], "mode": self.mode, "heading": yaw_now}  # fmt: skip
        self.received.append(self.last_setpoint)

    # --- frames ----------------------------------------------------------------------------------------
    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                client, _ = self._server.accept()
            except (TimeoutError, OSError):
                continue
            client.settimeout(0.5)
            with self._lock:
                self._clients.append(client)

    def _send_frame(self, seq: int) -> None:
        s = self.state
        rot = attitude(s)
        rgb = render(self.scenes, self.fisheye, s.p, rot, self.cfg.max_range, rgb=True).rgb[0]
        depth = render(self.scenes, self.erp, s.p, rot, self.cfg.max_range).depth[0, 0]
        img = (rgb.clamp(0, 1) * 255 + 0.5).to(torch.uint8).numpy()
        data = wire.encode(wire.WireFrame(seq, time.time(), self.t, img, depth.numpy()))
        with self._lock:
            clients = list(self._clients)
        for c in clients:
            try:
                c.sendall(data)
            except OSError:
                with self._lock:
                    self._clients.remove(c)
                c.close()
        self.stats["frames"] += 1

    def _camera_stalled(self) -> bool:
        return self._stalled or any(a <= self.t < a + d for a, d in self.cfg.stalls)

    # --- physics ---------------------------------------------------------------------------------------
    def _physics(self, dt: float) -> None:
        s = self.state
        yaw = float(s.yaw[0])
        live = self.mode == self.ap.mode and time.monotonic() - self.sp_time <= self.cfg.setpoint_timeout
        if live:
            self._hold_p = None  # the next hold holds wherever the vehicle is then
        v_sp = self.v_sp if live else self._hold(dt)
        yaw_cmd = self.yaw_sp if live and self.yaw_sp is not None else yaw  # no live setpoint: hold the heading
        c, sn = math.cos(yaw), math.sin(yaw)
        u = torch.tensor([[c * v_sp[0] + sn * v_sp[1], -sn * v_sp[0] + c * v_sp[1], v_sp[2]]], dtype=torch.float32)
        p_prev = s.p
        s = step(s, u, heading_velocity(s), torch.tensor([yaw_cmd], dtype=torch.float32), dt, self.sim_cfg,
                 generator=self.generator)  # fmt: skip
        scenes = self.scenes.moved(dt)
        swept = self.launcher.swept_hit(p_prev, s.p, scenes, s.dt, 0.15)
        s = resolve_collisions(s, scenes, 0.15, iterations=1)
        hit = bool(s.in_collision[0] | swept[0])
        if hit and not bool(self.state.in_collision[0]):
            self.stats["collisions"] += 1
            self._write("collision", t=self.t, p=s.p[0].tolist())
        if hit:
            self.stats["collision_time"] += dt
        self.state = replace(s, in_collision=torch.tensor([hit]))
        launches = int(self.launcher.throws.sum())
        self.scenes, self.launcher = self.launcher.update(scenes, s.t, s.p, s.v)
        self.stats["launches"] += int(self.launcher.throws.sum()) - launches
        self.t += dt

    def _hold(self, dt: float) -> np.ndarray:
        """World velocity setpoint of a flight controller's position hold (PX4 Hold, ArduPilot Loiter).

        A zero-velocity command alone drifts with the wind and thrust error (the simulator's ``k (u - v)`` has no
        integral): it sagged ~0.3 m/s. This is a PID on position, ``a = w^2 e - 2 w v + 0.3 w^3 int(e)``, fed to
        that velocity controller as ``u = v + a / k`` so that it commands exactly ``a``. Time, wind and the thrown
        spheres go on; the hold point is set when a hold begins (the start pose for the first).
        """
        p, v = self.state.p[0].double().numpy(), self.state.v[0].double().numpy()
        if self._hold_p is None:
            self._hold_p, self._hold_i = p.copy(), np.zeros(3)
        e, w = self._hold_p - p, HOLD_RATE
        self._hold_i = np.clip(self._hold_i + 0.3 * w**3 * e * dt, -HOLD_I_MAX, HOLD_I_MAX)
        return v + (w * w * e - 2.0 * w * v + self._hold_i) / self.sim_cfg.k

    def _write(self, kind: str, **fields) -> None:
        if self._log is not None:
            self._log.write(json.dumps({"type": kind, **fields}) + "\n")
            self._log.flush()

    def run(self) -> dict:
        """Step in real time until ``duration`` (simulated s) or :meth:`stop`.

        Heartbeats and telemetry follow the wall clock. When the machine cannot keep up (a slow render on a
        loaded CPU), the simulation drops the backlog beyond ``MAX_BACKLOG`` and runs slower than real time
        (``stats["dropped_s"]``) instead of freezing its MAVLink stream while it catches up.
        """
        cfg = self.cfg
        dt = 1.0 / cfg.physics_rate
        t0 = time.monotonic()
        next_tel = next_hb = next_cam = t0
        seq = 0
        try:
            while not self._stop.is_set():
                if cfg.duration is not None and self.t >= cfg.duration:
                    break
                self._receive()
                self._physics(dt)
                now = time.monotonic()
                if now >= next_hb:
                    self._send_heartbeat()
                    next_hb = max(next_hb + 0.5, now)
                if now >= next_tel:
                    self._send_telemetry()
                    next_tel = max(next_tel + 1.0 / cfg.telemetry_rate, now)
                if now >= next_cam:
                    next_cam = max(next_cam + 1.0 / cfg.camera_rate, now)
                    if not self._camera_stalled():
                        seq += 1
                        self._send_frame(seq)
                backlog = time.monotonic() - (t0 + self.t)
                if backlog > MAX_BACKLOG:
                    t0 += backlog - MAX_BACKLOG
                    self.stats["dropped_s"] += backlog - MAX_BACKLOG
                elif backlog < 0:
                    self._stop.wait(-backlog)
        finally:
            self._write("summary", t=self.t, **self.stats)
            self.close()
        return dict(self.stats)

    def close(self) -> None:
        self._stop.set()
        with self._lock:
            for c in self._clients:
                c.close()
            self._clients.clear()
        self._server.close()
        try:
            self.conn.close()
        except Exception:
            pass
        if self._log is not None and not self._log.closed:
            self._log.close()
