"""The deployment loop: panorama -> depth -> policy -> safety filter -> MAVLink setpoint, at a fixed rate.

Each cycle (:meth:`FlightLoop.cycle`):

1. **gate**: nothing is sent until a heartbeat is heard and the vehicle is in the autopilot's hand-over mode
   (PX4 OFFBOARD, ArduPilot GUIDED); with ``prime`` (PX4), zero-velocity holds stream while waiting for the
   mode, since PX4 enters OFFBOARD only while setpoints arrive. A lost heartbeat or a mode change (pilot took
   over) closes the gate again; re-opening restarts the episode (new hover point, fresh recurrent state).
2. **deadlines**: a panorama or state older than its deadline -> zero-velocity hold at the current heading,
   and a warning event (once per stall).
3. **perception** (new frames only), **decision** (the policy on the 10-D observation built from telemetry
   exactly as in training), **control** (command filter: speed, acceleration, geofence; heading-frame FLU ->
   FRD; one SET_POSITION_TARGET_LOCAL_NED).

Ctrl-C (SIGINT) or SIGTERM ends the loop after the current cycle and sends holds before returning.
"""

from __future__ import annotations

import re
import threading
import time
from dataclasses import asdict, dataclass, field, replace

import numpy as np
import torch

from fly360.control import PolicyController, Situation
from fly360.deploy.frames import heading_to_world, world_to_heading
from fly360.deploy.goals import Goal, Yaw
from fly360.deploy.log import FlyLog
from fly360.deploy.mavlink import Autopilot, MavlinkLink, Telemetry, autopilot_by_id, autopilot_by_name
from fly360.deploy.perception import Perception
from fly360.deploy.safety import CommandFilter, Deadlines, Geofence, Limits, gate, stale_inputs
from fly360.deploy.sources import Frame, Source
from fly360.errors import Fly360Error
from fly360.policies import Policy
from fly360.scene.primitives import Scene, SceneBatch
from fly360.sim import SimConfig, reset
from fly360.stopping import StopRequest


@dataclass
class FlyConfig:
    rate: float = 15.0  # Hz
    autopilot: str = "auto"  # px4 | ardupilot | auto (from the heartbeat)
    limits: Limits = field(default_factory=Limits)
    deadlines: Deadlines = field(default_factory=Deadlines)
    fence: Geofence | None = None
    fence_horizon: float = 1.0  # s of flight the geofence looks ahead
    max_speed: float = 2.0  # m/s, clip of the target velocity in the observation (as in training)
    safety_radius: float = 0.2  # m, the observation's r
    prime: bool = False
    duration: float | None = None  # s, stop after this long (None: until Ctrl-C)
    stop_holds: int = 5  # holds sent at shutdown, 20 ms apart

    def __post_init__(self) -> None:
        if not 1.0 <= self.rate <= 100.0:
            raise Fly360Error(f"--rate must be in 1..100 Hz (the paper flies at 15-30), got {self.rate}")


def telemetry_state(tel: Telemetry, gravity: float = 9.80665):
    """A one-drone :class:`fly360.sim.DroneState` carrying the telemetry, so the observation is built by the
    very function training used (thrust along the measured body z gives the up vector)."""
    p = torch.tensor(tel.p, dtype=torch.float32)[None]
    state = reset(p, SimConfig(randomize=False), v=torch.tensor(tel.v, dtype=torch.float32)[None],
                  yaw=torch.tensor([tel.yaw], dtype=torch.float32))  # fmt: skip
    return replace(state, thrust=torch.tensor(tel.up * gravity, dtype=torch.float32)[None])


class Decision:
    """The policy with its recurrent state (wraps :class:`PolicyController`, the benchmark's closed loop)."""

    def __init__(self, policy: Policy, max_speed: float, safety_radius: float) -> None:
        self.controller = PolicyController(policy)
        self.name = policy.name
        self.max_speed = torch.tensor([max_speed])
        self.radius = torch.tensor([safety_radius])
        self._empty = SceneBatch.from_scenes([Scene(ground=None)])  # never read: depth comes from perception

    def reset(self) -> None:
        self.controller.reset(1)

    @torch.inference_mode()
    def __call__(self, tel: Telemetry, goal: np.ndarray, depth: torch.Tensor) -> np.ndarray:
        """Heading-frame FLU velocity setpoint ``u`` (m/s)."""
        goal_t = torch.tensor(goal, dtype=torch.float32)[None]
        situation = Situation(telemetry_state(tel), self._empty, goal_t, self.max_speed, self.radius)
        u, _ = self.controller.act(situation, depth)
        return u[0].double().numpy()


class FlightLoop:
    def __init__(self, link: MavlinkLink, source: Source, perception: Perception, decision: Decision, goal: Goal,
                 yaw: Yaw, config: FlyConfig, log: FlyLog | None = None) -> None:  # fmt: skip
        self.link, self.source, self.perception, self.decision = link, source, perception, decision
        self.goal, self.yaw, self.config, self.log = goal, yaw, config, log
        self.filter = CommandFilter(config.limits, config.fence, config.fence_horizon)
        self.fixed_ap = None if config.autopilot == "auto" else autopilot_by_name(config.autopilot)
        self.engaged = False  # gate open and the episode started
        self.stopping = threading.Event()
        self.signal: str | None = None
        self.counts = {"cycles": 0, "fly": 0, "hold": 0, "gated": 0, "sent": 0}
        self._stale: tuple[str, ...] = ()
        self._gate_reason: str | None = None
        self._depth: torch.Tensor | None = None
        self._depth_seq: int | None = None
        self._last_time: float | None = None
        self.t0 = time.monotonic()

    # --- helpers ---------------------------------------------------------------------------------------
    def autopilot(self, tel: Telemetry) -> Autopilot | None:
        return self.fixed_ap or (autopilot_by_id(tel.autopilot) if tel.autopilot is not None else None)

    def event(self, message: str, **fields) -> None:
        if self.log is not None:
            self.log.write("event", t=time.monotonic() - self.t0, message=message, **fields)
        print(f"fly360 fly: {message}", flush=True)

    def _send(self, ap: Autopilot, v_world: np.ndarray, yaw_cmd: float | None, tel: Telemetry) -> dict:
        sp = self.link.send_velocity(world_to_heading(v_world, tel.yaw), yaw_cmd, ap)
        self.counts["sent"] += 1
        return {"v_world": v_world, "yaw": yaw_cmd, **sp.to_dict()}

    # --- one cycle -------------------------------------------------------------------------------------
    def cycle(self) -> dict:
        now = time.monotonic()
        dt = 1.0 / self.config.rate if self._last_time is None else now - self._last_time
        self._last_time = now
        tel, frame = self.link.telemetry(), self.source.latest()
        ap = self.autopilot(tel)
        rec: dict = {"t": now - self.t0, "cycle": self.counts["cycles"], "state": _state(tel, now),
                     "frame": _frame(frame, now), "command": None, "flags": []}  # fmt: skip
        self.counts["cycles"] += 1
        reason = gate(tel, ap, now, self.config.deadlines)
        if reason is not None:
            return self._gated(rec, reason, ap, tel)
        stale = tuple(stale_inputs(now, frame.received if frame else None, tel, self.config.deadlines))
        if not self.engaged and not any("position" in s or "attitude" in s for s in stale):
            self._engage(tel, now)  # only with a known pose: the hover point and held heading come from it
        if self.engaged:
            rec.update(goal=self.goal.position(now), yaw_cmd=self.yaw.command(tel.p, self.goal.target(now)))
        if stale or not self.engaged:
            if stale != self._stale:
                self.event(f"failsafe hold: {', '.join(stale)}", reasons=list(stale))
            self._stale = stale
            self.filter.reset(np.zeros(3))
            rec["command"] = self._send(ap, np.zeros(3), None, tel)  # yaw masked: the autopilot keeps its heading
            rec.update(status="hold", reasons=list(stale))
            self.counts["hold"] += 1
            return rec
        if self._stale:
            self.event("inputs fresh again: resuming the policy")
            self._stale = ()
        t1 = time.perf_counter()
        if frame.seq != self._depth_seq or self._depth is None:
            self._depth, self._depth_seq = self.perception(frame), frame.seq
        t2 = time.perf_counter()
        u = self.decision(tel, rec["goal"], self._depth)
        t3 = time.perf_counter()
        v_world, flags = self.filter.apply(heading_to_world(u, tel.yaw), tel.p, dt)
        rec["command"] = self._send(ap, v_world, rec["yaw_cmd"], tel)
        t4 = time.perf_counter()
        d = self._depth.flatten()
        rec.update(status="fly", flags=flags, policy_u=u, depth={"min": float(d.min()), "median": float(d.median())},
                   latency_ms={"perception": (t2 - t1) * 1e3, "decision": (t3 - t2) * 1e3,
                               "control": (t4 - t3) * 1e3})  # fmt: skip
        self.counts["fly"] += 1
        return rec

    def _gated(self, rec: dict, reason: str, ap: Autopilot | None, tel: Telemetry) -> dict:
        kind = re.sub(r"[\d.]+ s ago", "", reason)  # one event per cause, not one per second of a lost link
        if kind != self._gate_reason:
            self.event(reason)
            self._gate_reason = kind
        if self.engaged:
            self.engaged = False  # handed back (mode change or lost link): a later take-over starts afresh
        if self.config.prime and ap is not None and ap.name == "px4" and tel.heartbeat_at is not None \
                and not reason.startswith("heartbeat lost"):  # fmt: skip
            rec["command"] = self._send(ap, np.zeros(3), None, tel)
        rec.update(status="gated", reasons=[reason])
        self.counts["gated"] += 1
        return rec

    def _engage(self, tel: Telemetry, now: float) -> None:
        self.goal.start(tel.p, now)
        self.yaw.start(tel.yaw)
        self.decision.reset()
        self.filter.reset(tel.v)
        self.engaged, self._gate_reason, self._stale = True, None, ()
        self.event(f"vehicle in {tel.mode}: taking over at {np.round(tel.p, 2).tolist()}")

    # --- the loop --------------------------------------------------------------------------------------
    def run(self) -> dict:
        """Cycle at the configured rate until ``duration``, :meth:`stop` or Ctrl-C; then hold and summarise."""
        period = 1.0 / self.config.rate
        # Ctrl-C, or a service manager's stop: end the cycle, then hold (a repeat must not skip the holds)
        stop = StopRequest("holding position, then stopping", abort_on_repeat=False, on_request=self.stopping.set)
        if self.log is not None:
            self.log.write("header", config=_config_dict(self.config), policy=getattr(self.decision, "name", "?"),
                           backend=self.perception.name, rate=self.config.rate, connect=self.link.url)  # fmt: skip
        start = next_tick = time.monotonic()
        try:
            with stop:
                while not self.stopping.is_set():
                    if self.config.duration is not None and time.monotonic() - start >= self.config.duration:
                        break
                    c0 = time.perf_counter()
                    rec = self.cycle()
                    rec.setdefault("latency_ms", {})["cycle"] = (time.perf_counter() - c0) * 1e3
                    if self.log is not None:
                        self.log.write("cycle", **rec)
                    next_tick += period
                    delay = next_tick - time.monotonic()
                    if delay > 0:
                        self.stopping.wait(delay)
                    elif delay < -period:
                        next_tick = time.monotonic()  # overran by more than a cycle: do not try to catch up
        finally:
            self.signal = stop.signal
            self._shutdown()
        return dict(self.counts)

    def stop(self) -> None:
        self.stopping.set()

    def _shutdown(self) -> None:
        tel = self.link.telemetry()
        ap = self.autopilot(tel)
        held = False
        if self.engaged and ap is not None and gate(tel, ap, time.monotonic(), self.config.deadlines) is None:
            for _ in range(self.config.stop_holds):
                self.link.send_hold(ap)
                time.sleep(0.02)
            held = True
        reason = {"SIGINT": "Ctrl-C", None: "stopped" if self.stopping.is_set() else "duration reached"}.get(
            self.signal, self.signal
        )
        self.event(f"stopping ({reason}): " + ("vehicle left holding position" if held else "nothing to hold"))
        if self.log is not None:
            self.log.write("summary", **self.counts, held=held, rejected_packets=tel.rejected,
                           frame_errors=self.source.errors)  # fmt: skip


def _state(tel: Telemetry, now: float) -> dict:
    if tel.position_at is None:
        return {"p": None, "v": None, "yaw": None, "age": None, "mode": tel.mode}
    return {"p": tel.p, "v": tel.v, "yaw": tel.yaw, "age": now - tel.position_at, "mode": tel.mode}


def _frame(frame: Frame | None, now: float) -> dict | None:
    if frame is None:
        return None
    return {"seq": frame.seq, "age": now - frame.received, "stamp": frame.stamp}


def _config_dict(cfg: FlyConfig) -> dict:
    d = asdict(cfg)
    d["fence"] = None if cfg.fence is None else {"kind": type(cfg.fence).__name__.lower(), **asdict(cfg.fence)}
    return d
