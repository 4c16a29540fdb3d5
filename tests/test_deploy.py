"""Deployment runtime, unit level: frame conversions against hand-computed cases, failsafes, wire format, goals."""

import math
import socket

import numpy as np
import pytest
import torch

from fly360.deploy import wire
from fly360.deploy.frames import (
    attitude_enu_to_ned,
    attitude_ned_to_enu,
    enu_to_ned,
    flu_to_frd,
    frd_to_flu,
    heading_to_world,
    ned_to_enu,
    yaw_enu_to_ned,
    yaw_ned_to_enu,
)
from fly360.deploy.goals import PathGoal, Yaw, parse_goal, parse_position
from fly360.deploy.mavlink import Telemetry, autopilot_by_name, setpoint_fields
from fly360.deploy.safety import Box, CommandFilter, Cylinder, Deadlines, Limits, gate, parse_geofence, stale_inputs
from fly360.deploy.sources import DirectorySource, Frame, open_source, split_side_by_side
from fly360.errors import Fly360Error
from fly360.geometry import rpy_to_matrix


# --- frames ---------------------------------------------------------------------------------------------
def test_vector_conversions_hand_computed():
    assert enu_to_ned([1.0, 2.0, 3.0]).tolist() == [2.0, 1.0, -3.0]  # east 1, north 2, up 3
    assert ned_to_enu([2.0, 1.0, -3.0]).tolist() == [1.0, 2.0, 3.0]
    assert flu_to_frd([1.0, 2.0, 3.0]).tolist() == [1.0, -2.0, -3.0]  # 2 m/s left = -2 right, 3 up = -3 down
    assert frd_to_flu([1.0, -2.0, -3.0]).tolist() == [1.0, 2.0, 3.0]
    assert np.allclose(heading_to_world([1.0, 0.0, 0.0], math.pi / 2), [0.0, 1.0, 0.0])  # facing north


@pytest.mark.parametrize(
    ("enu", "ned"), [(0.0, math.pi / 2), (math.pi / 2, 0.0), (math.pi, -math.pi / 2), (-math.pi / 2, -math.pi)]
)
def test_yaw_conversion_hand_computed(enu, ned):
    # east is NED +90 deg, north is NED 0, west is NED -90, south is NED 180 (wrapped to -180)
    assert yaw_enu_to_ned(enu) == pytest.approx(ned)
    assert math.cos(yaw_ned_to_enu(ned) - enu) == pytest.approx(1.0)


def test_attitude_conversion_matches_fly360_geometry():
    rng = np.random.default_rng(0)
    for roll, pitch, yaw in rng.uniform([-0.6, -0.6, -math.pi], [0.6, 0.6, math.pi], (20, 3)):
        rot = attitude_ned_to_enu(roll, pitch, yaw)
        # FLU roll = FRD roll, FLU pitch (nose down positive in fly360's Ry) = -FRD pitch, yaw = pi/2 - yaw
        expected = rpy_to_matrix(torch.tensor([roll, -pitch, math.pi / 2 - yaw], dtype=torch.float64)).numpy()
        assert np.allclose(rot, expected, atol=1e-12)
        assert np.allclose(attitude_enu_to_ned(rot), (roll, pitch, yaw), atol=1e-9)
    nose_up = attitude_ned_to_enu(0.0, math.radians(10), math.pi / 2)  # facing east, 10 deg nose up
    assert np.allclose(nose_up @ [1, 0, 0], [math.cos(math.radians(10)), 0, math.sin(math.radians(10))])
    right_down = attitude_ned_to_enu(math.radians(20), 0.0, 0.0)  # facing north, rolled right: left side rises
    assert (right_down @ [0, 1, 0])[2] == pytest.approx(math.sin(math.radians(20)))


def test_setpoint_fields_px4_absolute_ardupilot_relative_yaw():
    px4, apm = autopilot_by_name("px4"), autopilot_by_name("ardupilot")
    sp = setpoint_fields(np.array([1.0, 2.0, 0.5]), 0.0, math.pi / 2, px4)
    assert (sp.frame, sp.vx, sp.vy, sp.vz) == (8, 1.0, -2.0, -0.5)  # MAV_FRAME_BODY_NED, FRD
    assert sp.yaw == pytest.approx(math.pi / 2)  # face east = NED 90 deg, absolute
    sp = setpoint_fields(np.array([1.0, 2.0, 0.5]), 0.0, math.pi / 2, apm)
    assert sp.frame == 9  # MAV_FRAME_BODY_OFFSET_NED
    assert sp.yaw == pytest.approx(math.pi / 2)  # now north (NED 0) -> east (NED 90): turn +90 deg
    assert setpoint_fields(np.zeros(3), math.pi / 2, math.pi / 2, apm).yaw == pytest.approx(0.0)
    hold = setpoint_fields(np.zeros(3), None, 1.0, px4)
    assert hold.yaw is None and hold.type_mask & 1024 and not hold.type_mask & (8 | 16 | 32)  # velocity used


# --- safety ---------------------------------------------------------------------------------------------
def test_speed_and_acceleration_clamps():
    f = CommandFilter(Limits(max_speed=2.5, max_accel=4.0))
    v, flags = f.apply(np.array([3.0, 4.0, 0.0]), np.zeros(3), 0.1)
    assert np.allclose(v, [1.5, 2.0, 0.0]) and flags == ["speed"]
    f.reset(np.zeros(3))
    v, flags = f.apply(np.array([2.0, 0.0, 0.0]), np.zeros(3), 0.1)
    assert np.allclose(v, [0.4, 0.0, 0.0]) and flags == ["accel"]  # 4 m/s^2 * 0.1 s
    v, _ = f.apply(np.array([2.0, 0.0, 0.0]), np.zeros(3), 0.1)
    assert np.allclose(v, [0.8, 0.0, 0.0])


def test_box_geofence_cuts_leaving_commands():
    fence = Box((0.0, 0.0, 0.0), (10.0, 10.0, 5.0))
    f = CommandFilter(Limits(10.0, 1e6), fence, horizon=1.0)
    v, flags = f.apply(np.array([3.0, 1.0, 0.0]), np.array([9.0, 5.0, 2.0]), 0.1)
    assert np.allclose(v, [1.0, 1.0, 0.0]) and "geofence" in flags  # 1 s ahead reaches x = 10 exactly
    outside = np.array([11.0, 5.0, 2.0])
    assert np.allclose(fence.cut(outside, np.array([1.0, 0.0, 0.0]), 1.0), [0.0, 0.0, 0.0])
    assert np.allclose(fence.cut(outside, np.array([-1.0, 0.0, 0.0]), 1.0), [-1.0, 0.0, 0.0])  # back in: kept


def test_cylinder_geofence_keeps_tangential_motion():
    fence = Cylinder(0.0, 0.0, 5.0, 0.5, 4.0)
    v = fence.cut(np.array([4.0, 0.0, 1.0]), np.array([3.0, 1.0, -2.0]), 1.0)
    assert np.allclose(v, [1.0, 1.0, -0.5])  # radial 3 -> 1 (1 m to the wall), tangential kept, floor at 0.5 m
    assert np.allclose(fence.cut(np.array([6.0, 0.0, 1.0]), np.array([1.0, 2.0, 0.0]), 1.0), [0.0, 2.0, 0.0])
    assert fence.contains(np.array([3.0, 3.0, 1.0])) and not fence.contains(np.array([4.0, 4.0, 1.0]))


def test_parse_geofence():
    assert parse_geofence("box:0,10,-5,5,0,4") == Box((0.0, -5.0, 0.0), (10.0, 5.0, 4.0))
    assert parse_geofence("cylinder:1,2,8,0.5,6") == Cylinder(1.0, 2.0, 8.0, 0.5, 6.0)
    assert parse_geofence(None) is None
    for bad in ("box:0,10,5", "cylinder:0,0,-1,0,5", "sphere:1,2,3", "box:10,0,0,1,0,1"):
        with pytest.raises(Fly360Error, match="geofence"):
            parse_geofence(bad)


def test_stale_inputs_and_gate():
    d = Deadlines(frame=0.3, state=0.3, heartbeat=3.0)
    fresh = Telemetry(heartbeat_at=9.9, autopilot=12, mode="OFFBOARD", system=1, position_at=9.95, attitude_at=9.95)
    assert stale_inputs(10.0, 9.9, fresh, d) == []
    assert stale_inputs(10.0, 9.5, fresh, d) == ["stale panorama"]
    assert stale_inputs(10.0, None, Telemetry(), d) == ["no panorama yet", "no position yet", "no attitude yet"]
    px4 = autopilot_by_name("px4")
    assert gate(fresh, px4, 10.0, d) is None
    assert "heartbeat" in gate(Telemetry(), px4, 10.0, d)
    assert "lost" in gate(fresh, px4, 14.0, d)
    assert "POSCTL" in gate(Telemetry(heartbeat_at=9.9, autopilot=12, mode="POSCTL"), px4, 10.0, d)
    assert "not ardupilot" in gate(fresh, autopilot_by_name("ardupilot"), 10.0, d)


# --- wire format and sources ------------------------------------------------------------------------------
def test_wire_round_trip_and_malformed_headers():
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 255, (2, 8, 8, 3), dtype=np.uint8)
    depth = rng.uniform(0.5, 30, (4, 8)).astype(np.float32)
    data = wire.encode(wire.WireFrame(7, 123.5, 4.25, rgb, depth))
    a, b = socket.socketpair()
    with a, b:
        a.sendall(data)
        got = wire.read_frame(b)
    assert (got.seq, got.stamp, got.sim_time) == (7, 123.5, 4.25)
    assert np.array_equal(got.rgb, rgb) and np.array_equal(got.depth, depth)
    with pytest.raises(ValueError, match="magic"):
        wire.parse_header(b"JUNK" + data[4 : wire.HEADER.size])
    bad_size = bytearray(data[: wire.HEADER.size])
    bad_size[-4:] = (123).to_bytes(4, "little")
    with pytest.raises(ValueError, match="payload"):
        wire.parse_header(bytes(bad_size))


def test_side_by_side_split_and_directory_source(tmp_path):
    img = np.zeros((4, 8, 3), np.uint8)
    img[:, 4:] = 200
    views = split_side_by_side(img, "dual-fisheye")
    assert views.shape == (2, 4, 4, 3) and views[0].max() == 0 and views[1].min() == 200
    assert split_side_by_side(img, "erp").shape == (1, 4, 8, 3)
    with pytest.raises(Fly360Error, match="twice as wide"):
        split_side_by_side(np.zeros((4, 4, 3), np.uint8), "erp")
    for i in range(3):
        np.savez(tmp_path / f"f{i:03d}.npz", rgb=np.full((2, 4, 4, 3), i, np.uint8), depth=np.full((4, 8), i + 1.0))
    src = DirectorySource(tmp_path, fps=200.0).start()
    src._thread.join(timeout=5)
    frame = src.latest()
    assert frame.seq == 3 and frame.rgb[0, 0, 0, 0] == 2 and frame.depth[0, 0] == 3.0
    for bad, match in (("dir:/nonexistent", "not a folder"), ("sitl:host", "sitl:HOST:PORT"), ("webcam", "expected")):
        with pytest.raises(Fly360Error, match=match):
            open_source(bad)


def test_oracle_perception_min_pools_truth_depth():
    from fly360.deploy.perception import Perception

    rng = np.random.default_rng(2)
    depth = rng.uniform(0.5, 30.0, (64, 128)).astype(np.float32)
    frame = Frame(1, 0.0, rng.integers(0, 255, (2, 48, 48, 3), dtype=np.uint8), "dual-fisheye", None, depth)
    out = Perception("oracle", 32, 64)(frame)
    brute = depth.reshape(32, 2, 64, 2).min(axis=(1, 3))  # the nearest surface of each 2x2 block
    assert out.shape == (1, 1, 32, 64) and np.allclose(out[0, 0].numpy(), brute)
    with pytest.raises(Fly360Error, match="truth depth"):
        Perception("oracle", 32, 64)(Frame(1, 0.0, frame.rgb, "dual-fisheye"))


# --- goals ------------------------------------------------------------------------------------------------
def test_goals_and_yaw(tmp_path):
    assert parse_position(b'{"p": [1, 2, 3]}').tolist() == [1, 2, 3]
    assert parse_position(b"4 5 6").tolist() == [4, 5, 6]
    for junk in (b"\xff\xfe", b"1 2", b'{"p": [1, "x", 3]}', b"nan 1 2", b"{"):
        assert parse_position(junk) is None
    path = PathGoal(np.array([[0.0, 0, 2], [10.0, 0, 2]]), speed=1.5)
    path.start(np.zeros(3), 100.0)
    assert np.allclose(path.position(102.0), [3.0, 0.0, 2.0])  # 1.5 m/s for 2 s
    assert np.allclose(path.position(200.0), [10.0, 0.0, 2.0])  # clamped at the end
    hover = parse_goal("hover")
    hover.start(np.array([1.0, 2.0, 3.0]), 0.0)
    assert hover.position(5.0).tolist() == [1.0, 2.0, 3.0]
    assert parse_goal("hover:4,5,6").position(0.0).tolist() == [4.0, 5.0, 6.0]
    yaw = Yaw("face:0,10")
    assert yaw.command(np.zeros(3), None) == pytest.approx(math.pi / 2)
    assert Yaw("90").command(np.zeros(3), None) == pytest.approx(math.pi / 2)
    held = Yaw("hold")
    held.start(0.7)
    assert held.command(np.zeros(3), None) == 0.7
    for bad in ("orbit", "path:/nonexistent.json", "follow:x"):
        with pytest.raises(Fly360Error):
            parse_goal(bad)
    with pytest.raises(Fly360Error, match="--yaw"):
        Yaw("left")


def test_mavsdk_backend_missing_gives_clear_error():
    pytest.importorskip("pymavlink")
    try:
        import mavsdk  # noqa: F401

        pytest.skip("mavsdk is installed here")
    except ImportError:
        pass
    from fly360.deploy.mavsdk_link import MavsdkLink

    with pytest.raises(Fly360Error, match=r"fly360\[mavsdk\]"):
        MavsdkLink("udp://:14540")


# --- the loop's decisions, without sockets ------------------------------------------------------------------
class _Link:
    url = "fake"

    def __init__(self, tel: Telemetry) -> None:
        self.tel, self.sent = tel, []

    def telemetry(self) -> Telemetry:
        return self.tel

    def send_velocity(self, v, yaw, ap):
        self.sent.append(setpoint_fields(np.asarray(v), yaw, self.tel.yaw, ap))
        return self.sent[-1]

    def send_hold(self, ap):
        return self.send_velocity(np.zeros(3), None, ap)


class _Source:
    errors = 0

    def __init__(self, frame):
        self.frame = frame

    def latest(self):
        return self.frame


class _Perception:
    name = "constant"

    def __call__(self, frame):
        return torch.full((1, 1, 4, 8), 5.0)


class _Decision:
    """Always asks for 5 m/s forward (heading frame)."""

    def reset(self) -> None:
        pass

    def __call__(self, tel, goal, depth):
        return np.array([5.0, 0.0, 0.0])


def test_flight_loop_gate_clamps_and_stale_state_hold():
    import time
    from dataclasses import replace

    from fly360.deploy.goals import HoverGoal
    from fly360.deploy.runtime import FlightLoop, FlyConfig

    now = time.monotonic()
    link = _Link(Telemetry())
    frame = Frame(1, now, np.zeros((2, 8, 8, 3), np.uint8), "dual-fisheye")
    loop = FlightLoop(link, _Source(frame), _Perception(), _Decision(), HoverGoal(), Yaw("hold"),
                      FlyConfig(rate=10.0, autopilot="px4", limits=Limits(3.0, 4.0),
                                deadlines=Deadlines(frame=10.0, state=0.3, heartbeat=3.0)))  # fmt: skip
    t_gated = time.monotonic()
    rec = loop.cycle()
    assert rec["status"] == "gated" and not link.sent  # no heartbeat: nothing sent
    time.sleep(0.1)
    link.tel = Telemetry(heartbeat_at=now, autopilot=12, mode="OFFBOARD", system=1, position_at=now,
                         attitude_at=now, p=np.array([1.0, 2.0, 3.0]), yaw=math.pi / 2)  # fmt: skip
    rec = loop.cycle()
    elapsed = time.monotonic() - t_gated
    assert rec["status"] == "fly" and rec["goal"] == pytest.approx([1.0, 2.0, 3.0])
    assert set(rec["flags"]) == {"speed", "accel"}
    v = np.array(rec["command"]["v_world"])
    assert v[0] == pytest.approx(0.0, abs=1e-9) and v[2] == 0.0  # forward is north here
    assert 4.0 * 0.1 <= v[1] <= 4.0 * elapsed  # from rest at 4 m/s^2 over the time since the last cycle
    assert link.sent[-1].vx == pytest.approx(float(np.linalg.norm(v))) and link.sent[-1].vy == pytest.approx(0.0)
    link.tel = replace(link.tel, position_at=time.monotonic() - 1.0)
    rec = loop.cycle()
    assert rec["status"] == "hold" and "stale position" in rec["reasons"]
    assert (link.sent[-1].vx, link.sent[-1].vy, link.sent[-1].vz, link.sent[-1].yaw) == (0.0, 0.0, 0.0, None)
    n = len(link.sent)
    link.tel = replace(link.tel, mode="POSCTL", position_at=time.monotonic())
    rec = loop.cycle()
    assert rec["status"] == "gated" and len(link.sent) == n and not loop.engaged  # the pilot took over


def test_video_source_plays_side_by_side_frames(tmp_path):
    cv2 = pytest.importorskip("cv2")
    from fly360.deploy.sources import VideoSource

    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (32, 16))
    for i in range(4):
        img = np.zeros((16, 32, 3), np.uint8)
        img[:, 16:] = 40 * (i + 1)  # the back fisheye brightens frame by frame
        writer.write(img)
    writer.release()
    src = VideoSource(path, fps=500.0).start()
    src._thread.join(timeout=5)
    frame = src.latest()
    src.close()
    assert frame.seq == 4 and frame.rgb.shape == (2, 16, 16, 3)
    assert frame.rgb[0].mean() < 10 and abs(float(frame.rgb[1].mean()) - 160) < 10
