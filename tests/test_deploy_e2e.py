"""Deployment runtime end to end on loopback: `fly360 sitl` and `fly360 fly` exchanging real MAVLink packets.

Each test runs the simulated vehicle in a thread and the flight loop in the test's (main) thread, on ephemeral
ports, for a few seconds.
"""

import json
import math
import os
import signal
import socket
import struct
import threading
from pathlib import Path

import numpy as np
import pytest
import torch
from pymavlink import mavutil

from fly360.deploy.frames import world_to_heading
from fly360.deploy.log import plot_fly_log, read_fly_log
from fly360.deploy.loopback import hover_in_sitl
from fly360.deploy.runtime import FlyConfig
from fly360.deploy.safety import Deadlines
from fly360.deploy.sitl import Sitl, SitlConfig
from fly360.policies import build, load, save

WEIGHTS = Path(__file__).resolve().parents[1] / "weights" / "fly360"


@pytest.fixture(scope="module")
def policy(tmp_path_factory):
    """The shipped weights when present, else a small fly360 network saved and loaded like a checkpoint."""
    if WEIGHTS.is_dir():
        return load(WEIGHTS)
    path = save(build("fly360", height=32, width=64, hidden=32), tmp_path_factory.mktemp("policy") / "fly360")
    return load(path)


def fly(policy, tmp_path, *, sitl_kw=None, fly_kw=None, during=None):
    """Run sitl + fly for ``fly_kw['duration']`` s; ``during(sitl, link)`` runs in a thread meanwhile."""
    torch.manual_seed(0)
    # Generous deadlines unless a test is about them: the shared CI cores must not trigger holds by themselves.
    fly_cfg = FlyConfig(**{"duration": 3.0, "deadlines": Deadlines(frame=1.0, state=1.0), **(fly_kw or {})})
    sitl_cfg = SitlConfig(camera_size=64, **(sitl_kw or {}))
    counts, sitl = hover_in_sitl(policy, sitl_cfg, fly_cfg, tmp_path / "fly.jsonl", during)
    return counts, read_fly_log(tmp_path / "fly.jsonl"), sitl


def cycles(records, status=None):
    return [r for r in records if r["type"] == "cycle" and (status is None or r["status"] == status)]


def test_hover_with_thrown_spheres_real_packets_both_ways(policy, tmp_path):
    # launched at once so they arrive (8 m at 5 m/s) well inside the 3 s even when a loaded machine slows the
    # simulation below real time
    counts, records, sitl = fly(policy, tmp_path, sitl_kw={"first_launch": (0.0, 0.3), "obstacle_speed": 5.0})
    flown = cycles(records, "fly")
    assert len(flown) >= 20 and counts["sent"] >= len(flown)  # ~15 Hz for 3 s
    assert sitl.stats["setpoints"] >= len(flown) and sitl.stats["rejected"] == 0
    assert sitl.stats["launches"] >= 3 and sitl.stats["frames"] >= 20
    # every command the loop logged arrived, through FLU->FRD and ENU->NED and back, as the same world velocity
    # once the vehicle's heading at receipt is swapped for the telemetry heading the loop rotated it with (the
    # vehicle turns a little in between, more so on a loaded machine); a swapped axis or sign would be off by
    # the whole vector, and the heading itself barely moves (yaw held)
    got = np.array([s["v_world"] for s in sitl.received])
    heading = np.array([s["heading"] for s in sitl.received])
    for rec in flown:
        sent, yaw_used = np.array(rec["command"]["v_world"]), rec["state"]["yaw"]
        turn = heading - yaw_used  # undo the rotation by the heading change about the vertical
        as_sent = np.array([world_to_heading(g, t) for g, t in zip(got, turn, strict=True)])
        best = np.linalg.norm(as_sent - sent, axis=1).argmin()
        assert np.linalg.norm(as_sent[best] - sent) <= 1e-4 * np.linalg.norm(sent) + 1e-5
        assert abs(math.remainder(turn[best], 2 * math.pi)) < 0.05
        assert rec["command"]["frame"] == mavutil.mavlink.MAV_FRAME_BODY_NED
    # yaw held at the take-over heading: PX4's absolute NED yaw decodes back to the same ENU heading
    yaw0 = flown[0]["yaw_cmd"]
    yaws = [s["yaw"] for s in sitl.received if s["yaw"] is not None]  # holds mask the yaw out
    assert len(yaws) >= len(flown) and all(abs(math.remainder(y - yaw0, 2 * math.pi)) < 1e-5 for y in yaws)
    # the hover point is where the vehicle was when the loop took over, never a default before telemetry
    assert np.allclose(flown[0]["goal"], sitl.start_position, atol=0.3)
    # telemetry went the other way: every position the loop used is one the vehicle sent (ENU -> NED -> ENU)
    track = np.array(sitl.sent_positions)
    for rec in flown:
        assert np.abs(track - np.array(rec["state"]["p"])).max(axis=1).min() < 1e-5
    depth_min = [r["depth"]["min"] for r in flown]
    assert max(depth_min) - min(depth_min) > 0.1, depth_min  # the panorama changes as spheres fly by
    assert all(set(r["latency_ms"]) >= {"perception", "decision", "control"} for r in flown)
    assert sitl.last_setpoint["v_world"] == [0.0, 0.0, 0.0]  # stop: the last thing sent is a hold
    assert plot_fly_log(tmp_path / "fly.jsonl", tmp_path / "fly.png").stat().st_size > 10_000


def test_camera_stall_triggers_hold_then_resumes(policy, tmp_path):
    _, records, sitl = fly(policy, tmp_path, sitl_kw={"objects": 0, "stalls": [(1.0, 1.2)]},
                           fly_kw={"duration": 3.2, "deadlines": Deadlines(frame=0.3, state=1.0)})  # fmt: skip
    first_fly = cycles(records, "fly")[0]["t"]
    held = [r for r in cycles(records, "hold") if r["t"] > first_fly]  # (before the first frame: "no panorama")
    assert len(held) >= 8  # about 0.9 s of the 1.2 s stall beyond the 0.3 s deadline, at 15 Hz
    assert all("stale panorama" in r["reasons"] for r in held)
    assert all(r["command"]["v_world"] == [0.0, 0.0, 0.0] for r in held)
    events = [r["message"] for r in records if r["type"] == "event"]
    assert any("failsafe hold: stale panorama" in m for m in events)
    assert any("resuming" in m for m in events)
    last_hold = max(r["t"] for r in held)
    assert any(r["t"] > last_hold for r in cycles(records, "fly"))  # flying again after the stall


def test_mode_and_heartbeat_gating_ardupilot(policy, tmp_path):
    seen = {}

    def switch(sitl, link, loop):
        threading.Event().wait(1.2)
        seen["before"] = sitl.stats["setpoints"]
        sitl.set_mode("GUIDED")

    _, records, sitl = fly(policy, tmp_path, sitl_kw={"autopilot": "ardupilot", "mode": "LOITER", "objects": 0},
                           fly_kw={"duration": 2.5}, during=switch)  # fmt: skip
    assert seen["before"] == 0  # nothing at all was sent while the vehicle was in LOITER
    gated = cycles(records, "gated")
    assert len(gated) >= 10 and all(r["command"] is None for r in gated)
    assert any("LOITER" in r["reasons"][0] and "GUIDED" in r["reasons"][0] for r in gated)
    assert sitl.stats["setpoints"] > 5 and sitl.last_setpoint["frame"] == mavutil.mavlink.MAV_FRAME_BODY_OFFSET_NED
    assert all(s["mode"] == "GUIDED" for s in sitl.received)
    assert cycles(records, "fly")[0]["t"] > 1.1


def _garbage(sitl, link, loop):
    """Random bytes, truncated frames and well-formed packets with NaN fields at every port of both sides."""
    rng = np.random.default_rng(3)
    threading.Event().wait(0.5)
    mav = mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    nan_sp = mav.set_position_target_local_ned_encode(0, 1, 1, 8, 0b100111000111, 0, 0, 0, math.nan, 0, 0,
                                                      0, 0, 0, 0, 0).pack(mav)  # fmt: skip
    nan_pos = mav.local_position_ned_encode(0, math.nan, 0, 0, 0, 0, 0).pack(mav)
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ports = [link.local_port, sitl.mavlink_port]
    for i in range(60):
        junk = rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes()
        for port in ports:
            udp.sendto(junk, ("127.0.0.1", port))
            udp.sendto(b"\xfd" + junk[:20], ("127.0.0.1", port))  # a MAVLink 2 start byte, then nonsense
            udp.sendto(nan_sp if port == sitl.mavlink_port else nan_pos, ("127.0.0.1", port))
        if i % 20 == 0:
            with socket.create_connection(("127.0.0.1", sitl.frame_port)) as tcp:
                tcp.sendall(junk + struct.pack("<I", 0xFFFFFFFF))
        threading.Event().wait(0.02)
    udp.close()


def test_garbage_and_malformed_packets_crash_neither_side(policy, tmp_path):
    counts, records, sitl = fly(policy, tmp_path, sitl_kw={"objects": 0}, fly_kw={"duration": 3.0}, during=_garbage)
    summary = records[-1]
    assert summary["type"] == "summary" and summary["rejected_packets"] > 0
    assert sitl.stats["rejected"] >= 30 or sitl.stats["bad_packets"] > 0
    assert sitl.stats["rejected"] > 0  # the NaN setpoints were refused, not flown
    assert all(all(math.isfinite(x) for x in s["v_world"]) for s in sitl.received)
    late = [r for r in cycles(records, "fly") if r["t"] > 2.0]
    assert len(late) >= 10  # still flying at the end


def test_sigint_stops_cleanly_with_a_hold(policy, tmp_path):
    def interrupt(sitl, link, loop):
        threading.Event().wait(1.5)
        os.kill(os.getpid(), signal.SIGINT)

    counts, records, sitl = fly(policy, tmp_path, sitl_kw={"objects": 0}, fly_kw={"duration": 10.0},
                                during=interrupt)  # fmt: skip
    assert counts["cycles"] < 40  # stopped at ~1.5 s, long before the 10 s duration
    assert records[-1]["held"] is True
    assert any("Ctrl-C" in r["message"] for r in records if r["type"] == "event")
    tail = list(sitl.received)[-5:]
    assert all(s["v_world"] == [0.0, 0.0, 0.0] for s in tail)


def test_prime_streams_holds_that_px4_ignores_until_offboard(policy, tmp_path):
    _, records, sitl = fly(policy, tmp_path, sitl_kw={"mode": "POSCTL", "objects": 0},
                           fly_kw={"duration": 1.5, "prime": True})  # fmt: skip
    assert all(r["status"] == "gated" for r in cycles(records) if r["state"]["p"] is not None)
    assert sitl.stats["setpoints"] >= 5  # streamed so that the pilot can switch to OFFBOARD
    assert all(s["v_world"] == [0.0, 0.0, 0.0] and s["mode"] == "POSCTL" for s in sitl.received)
    assert float(torch.linalg.norm(sitl.state.v)) < 0.5  # not in OFFBOARD: the vehicle did not obey anything


def test_follow_goal_from_a_udp_position_stream():
    from fly360.deploy.goals import StreamGoal

    goal = StreamGoal(0, offset=np.array([-5.0, 0.0, 0.0]))
    try:
        goal.start(np.array([1.0, 1.0, 1.0]), 0.0)
        assert goal.position(0.0).tolist() == [1.0, 1.0, 1.0]  # nothing heard yet: hover
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for data in (b"garbage", b'{"p": [10, 2, 1.5]}'):
                s.sendto(data, ("127.0.0.1", goal.port))
        for _ in range(50):
            if goal.latest is not None:
                break
            threading.Event().wait(0.02)
        assert goal.position(1.0).tolist() == [5.0, 2.0, 1.5] and goal.target(1.0).tolist() == [10.0, 2.0, 1.5]
        assert goal.rejected == 1
    finally:
        goal.close()


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sitl_holds_position_before_the_first_setpoint_and_after_they_stop(seed):
    """Wind, drag, thrust error and gusts on (``randomize``), no client: it holds like PX4 / ArduPilot in Hold.

    Before the fix it obeyed a zero-velocity command with no position loop and drifted ~0.3 m/s (1.8 m sag).
    """
    sitl = Sitl(SitlConfig(seed=seed, objects=0, port=_free_port(socket.SOCK_DGRAM), frame_port=0))
    try:
        dt, steps = 1.0 / sitl.cfg.physics_rate, round(sitl.cfg.physics_rate)
        yaw0 = float(sitl.state.yaw[0])

        def track(seconds, stream=None):
            out = []
            for _ in range(round(seconds * steps)):
                if stream is not None:
                    sitl._setpoint(stream)  # a 30 Hz setpoint stream, stepped faster than real time
                sitl._physics(dt)
                out.append(sitl.state.p[0].double().numpy())
            return np.array(out)

        waiting = track(8.0)  # 8 s simulated, nothing heard from a client
        assert np.linalg.norm(waiting - sitl.start_position, axis=1).max() < 0.15
        assert abs(float(sitl.state.yaw[0]) - yaw0) < 1e-4 and float(torch.linalg.norm(sitl.state.v)) < 0.15
        # then a client flies it north at 1 m/s for 1 s and goes silent: the offboard-loss failsafe holds there
        mav = mavutil.mavlink.MAVLink(None, srcSystem=255, srcComponent=1)
        north = mav.set_position_target_local_ned_encode(0, 1, 1, mavutil.mavlink.MAV_FRAME_LOCAL_NED, 0xDC7,
                                                         0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0)  # fmt: skip
        flown = track(1.0, north)
        assert flown[-1][1] - waiting[-1][1] > 0.1  # it obeyed the setpoints (from rest, through k = 1 1/s)
        sitl.sp_time = -math.inf  # the stream is older than setpoint_timeout
        lost = sitl.state.p[0].double().numpy()
        held = track(6.0)
        assert np.linalg.norm(held - lost, axis=1).max() < 0.3  # braking from 1 m/s, then back
        assert np.linalg.norm(held[-3 * steps :] - lost, axis=1).max() < 0.15
        assert float(torch.linalg.norm(sitl.state.v)) < 0.15
    finally:
        sitl.close()


@pytest.mark.slow
def test_cli_sitl_and_fly_subprocesses_sigterm_leaves_a_hold(tmp_path):
    import subprocess
    import sys
    import time

    ckpt = save(build("fly360", height=32, width=64, hidden=32), tmp_path / "ckpt")
    udp, tcp = _free_port(socket.SOCK_DGRAM), _free_port(socket.SOCK_STREAM)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}
    cli = [sys.executable, "-m", "fly360.cli"]
    sitl = subprocess.Popen([*cli, "sitl", "--port", str(udp), "--frame-port", str(tcp), "--objects", "1",
                             "--duration", "60", "--log", str(tmp_path / "sitl.jsonl")], env=env,
                            stdout=subprocess.PIPE, text=True)  # fmt: skip
    fly_log = tmp_path / "fly.jsonl"
    fly = subprocess.Popen([*cli, "fly", "--checkpoint", str(ckpt), "--connect", f"udpin:127.0.0.1:{udp}",
                            "--camera", f"sitl:127.0.0.1:{tcp}", "--duration", "60", "--log", str(fly_log),
                            "--frame-deadline", "1", "--state-deadline", "1"], env=env,
                           stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        deadline = time.monotonic() + 40
        while time.monotonic() < deadline:
            if fly_log.is_file() and sum('"status": "fly"' in line for line in fly_log.open()) >= 10:
                break
            time.sleep(0.2)
        fly.terminate()  # SIGTERM, as a service manager stops it
        out, _ = fly.communicate(timeout=20)
        assert fly.returncode == 0, out
        summary = read_fly_log(fly_log)[-1]
        assert summary["type"] == "summary" and summary["held"] is True and summary["fly"] >= 10
        assert "SIGTERM" in out
    finally:
        for proc in (fly, sitl):
            if proc.poll() is None:
                proc.terminate()
        sitl_out, _ = sitl.communicate(timeout=20)
    stats = json.loads(sitl_out.strip().splitlines()[-1])
    assert stats["setpoints"] >= 10
