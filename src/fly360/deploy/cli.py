"""``fly360 fly`` (the deployment loop on a real or simulated vehicle) and ``fly360 sitl`` (the simulated one)."""

from __future__ import annotations

import argparse
import contextlib
import json
from pathlib import Path

DEFAULT_WEIGHTS = Path("weights/fly360")


def register(sub: argparse._SubParsersAction) -> None:
    f = sub.add_parser("fly", help="fly a policy on a flight controller over MAVLink (PX4 offboard / ArduPilot guided)",
                       description="Panorama -> depth -> policy -> body-frame velocity + yaw setpoints, with "
                       "failsafes. See docs/deployment.md.")  # fmt: skip
    f.add_argument("--checkpoint", default=None, help=f"policy checkpoint directory (default {DEFAULT_WEIGHTS})")
    f.add_argument("--exact-policy", action="store_true", help="run the fp32 network instead of the fast path")
    f.add_argument("--connect", default="udpin:0.0.0.0:14550", help="pymavlink connection string")
    f.add_argument("--baud", type=int, default=57600, help="serial baud rate")
    f.add_argument("--mavsdk", action="store_true", help="send through MAVSDK instead of pymavlink (extra 'mavsdk')")
    f.add_argument("--autopilot", default="auto", choices=["auto", "px4", "ardupilot"])
    f.add_argument("--camera", default="sitl:127.0.0.1:14660",
                   help="panorama source: sitl:HOST:PORT, camera:FRONT,BACK, video:FILE, dir:PATH")  # fmt: skip
    f.add_argument("--layout", default="dual-fisheye", choices=["dual-fisheye", "erp"], help="frame layout")
    f.add_argument("--fisheye-fov", type=float, default=200.0, help="full field of view of each fisheye (deg)")
    f.add_argument("--source-fps", type=float, default=15.0, help="playback rate of dir: sources")
    f.add_argument("--backend", default="oracle", help="depth backend: oracle (SITL truth), panodepth, unik3d")
    f.add_argument("--depth-checkpoint", default=None, help="checkpoint of the depth backend")
    f.add_argument("--pano-height", type=int, default=None, help="ERP height the depth backend works at")
    f.add_argument("--goal", default="hover", help="hover | hover:X,Y,Z | path:FILE.json | follow:PORT")
    f.add_argument("--path-speed", type=float, default=1.0, help="m/s along a path goal")
    f.add_argument("--follow-offset", default="0,0,0", help="goal = target + this offset (m, ENU)")
    f.add_argument("--yaw", default="hold", help="hold | DEGREES (ENU) | face:X,Y | target")
    f.add_argument("--rate", type=float, default=15.0, help="control rate (Hz)")
    f.add_argument("--max-speed", type=float, default=2.0, help="target-velocity clip in the observation (m/s)")
    f.add_argument("--speed-limit", type=float, default=3.0, help="clamp of the commanded speed (m/s)")
    f.add_argument("--accel-limit", type=float, default=4.0, help="clamp of the command's change (m/s^2)")
    f.add_argument("--geofence", default=None, help="box:X0,X1,Y0,Y1,Z0,Z1 or cylinder:CX,CY,R,Z0,Z1 (m, ENU)")
    f.add_argument("--frame-deadline", type=float, default=0.3, help="hold when no new panorama for this long (s)")
    f.add_argument("--state-deadline", type=float, default=0.3, help="hold when telemetry is this old (s)")
    f.add_argument("--heartbeat-deadline", type=float, default=3.0, help="stop sending after this long (s)")
    f.add_argument("--prime", action="store_true", help="PX4: stream holds before OFFBOARD so it can be entered")
    f.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    f.add_argument("--log", default="fly.jsonl", help="fly log (JSON lines; draw it with fly360 replay)")
    f.add_argument("--threads", type=int, default=1, help="torch threads for perception and the policy")
    f.set_defaults(func=_fly)

    s = sub.add_parser("sitl", help="a simulated vehicle speaking MAVLink on local UDP, serving rendered panoramas",
                       description="Our dynamics and a scene behind a MAVLink vehicle; frames on TCP.")  # fmt: skip
    s.add_argument("--scene", default="park", help="procedural world (park, urban, forest, factory) or FILE.json")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--host", default="127.0.0.1")
    s.add_argument("--port", type=int, default=14550, help="UDP port fly360 fly listens on")
    s.add_argument("--frame-port", type=int, default=14660, help="TCP port of the frame stream")
    s.add_argument("--autopilot", default="px4", choices=["px4", "ardupilot"])
    s.add_argument("--mode", default=None, help="initial mode (default OFFBOARD / GUIDED)")
    s.add_argument("--objects", type=int, default=3, help="spheres thrown at the vehicle")
    s.add_argument("--obstacle-speed", type=float, default=2.5)
    s.add_argument("--obstacle-radius", type=float, default=0.3)
    s.add_argument("--camera-size", type=int, default=96, help="pixels per fisheye image")
    s.add_argument("--camera-rate", type=float, default=15.0)
    s.add_argument("--telemetry-rate", type=float, default=30.0)
    s.add_argument("--start", type=float, nargs=3, default=None, metavar=("X", "Y", "Z"))
    s.add_argument("--stall", action="append", default=[], metavar="AT:FOR",
                   help="camera stall: no frames from AT s for FOR s (repeatable)")  # fmt: skip
    s.add_argument("--no-randomize", action="store_true", help="nominal dynamics: no wind, drag spread, noise")
    s.add_argument("--duration", type=float, default=None)
    s.add_argument("--log", default=None, help="collision log (JSON lines)")
    s.set_defaults(func=_sitl)


def _floats(text: str, n: int, what: str) -> list[float]:
    from fly360.errors import Fly360Error

    try:
        vals = [float(x) for x in text.split(",")]
    except ValueError:
        vals = []
    if len(vals) != n:
        raise Fly360Error(f"{what}: expected {n} comma-separated numbers, got {text!r}")
    return vals


def load_policy(checkpoint: str | None, fast: bool):
    """The policy of ``checkpoint`` (default ``weights/fly360``), through the fast path unless told not to."""
    from fly360.errors import Fly360Error
    from fly360.policies import load

    path = Path(checkpoint) if checkpoint else DEFAULT_WEIGHTS
    if not path.exists():
        raise Fly360Error(f"policy checkpoint {path} not found: pass --checkpoint DIR (train one with fly360 train)")
    policy = load(path)
    if fast:
        from fly360.policies.inference import optimize_for_inference

        try:
            policy = optimize_for_inference(policy)
        except Fly360Error:
            pass  # a network without a fast path runs as trained
    return policy


def _fly(args: argparse.Namespace) -> int:
    import numpy as np
    import torch

    from fly360.deploy.goals import Yaw, parse_goal
    from fly360.deploy.log import FlyLog
    from fly360.deploy.perception import Perception
    from fly360.deploy.runtime import Decision, FlightLoop, FlyConfig
    from fly360.deploy.safety import Deadlines, Limits, parse_geofence
    from fly360.deploy.sources import open_source

    torch.set_num_threads(max(1, args.threads))
    config = FlyConfig(
        rate=args.rate, autopilot=args.autopilot, limits=Limits(args.speed_limit, args.accel_limit),
        deadlines=Deadlines(args.frame_deadline, args.state_deadline, args.heartbeat_deadline),
        fence=parse_geofence(args.geofence), max_speed=args.max_speed, prime=args.prime, duration=args.duration,
    )  # fmt: skip
    policy = load_policy(args.checkpoint, not args.exact_policy)
    spec = policy.spec
    if spec.rig != "erp":
        from fly360.errors import Fly360Error

        raise Fly360Error(f"fly360 fly needs an ERP-panorama policy; {policy.name!r} takes a {spec.rig} rig")
    perception = Perception(args.backend, spec.height, spec.width, checkpoint=args.depth_checkpoint,
                            fisheye_fov=args.fisheye_fov, pano_height=args.pano_height)  # fmt: skip
    yaw = Yaw(args.yaw)
    with contextlib.ExitStack() as stack:  # whatever was opened is closed again, also on an error
        goal = parse_goal(args.goal, path_speed=args.path_speed,
                          offset=np.array(_floats(args.follow_offset, 3, "--follow-offset")))  # fmt: skip
        stack.callback(goal.close)
        source = open_source(args.camera, layout=args.layout, fps=args.source_fps)
        stack.callback(source.close)
        if args.mavsdk:
            from fly360.deploy.mavsdk_link import MavsdkLink

            link = MavsdkLink(args.connect)
        else:
            from fly360.deploy.mavlink import MavlinkLink

            link = MavlinkLink(args.connect, baud=args.baud)
        stack.callback(link.close)
        log = FlyLog(args.log)
        stack.callback(log.close)
        decision = Decision(policy, config.max_speed, config.safety_radius)
        counts = FlightLoop(link, source, perception, decision, goal, yaw, config, log).run()
    print(json.dumps({"log": str(args.log), **counts}))
    return 0


def _sitl(args: argparse.Namespace) -> int:
    import signal

    import torch

    from fly360.deploy.sitl import Sitl, SitlConfig

    torch.set_num_threads(1)
    stalls = [tuple(_floats(s.replace(":", ","), 2, "--stall AT:FOR")) for s in args.stall]
    cfg = SitlConfig(
        scene=args.scene, seed=args.seed, host=args.host, port=args.port, frame_port=args.frame_port,
        autopilot=args.autopilot, mode=args.mode, objects=args.objects, obstacle_speed=args.obstacle_speed,
        obstacle_radius=args.obstacle_radius, camera_size=args.camera_size, camera_rate=args.camera_rate,
        telemetry_rate=args.telemetry_rate, start=tuple(args.start) if args.start else None, stalls=stalls,
        randomize=not args.no_randomize, duration=args.duration, log=args.log,
    )  # fmt: skip
    sitl = Sitl(cfg)
    signal.signal(signal.SIGTERM, lambda *_: sitl.stop())  # stop cleanly: the summary gets written
    p = sitl.state.p[0].tolist()
    print(f"fly360 sitl: {cfg.autopilot} vehicle in {sitl.mode} at {[round(x, 2) for x in p]} in {cfg.scene}; "
          f"MAVLink to udp {cfg.host}:{cfg.port}, frames on tcp {cfg.host}:{sitl.frame_port}", flush=True)  # fmt: skip
    try:
        stats = sitl.run()
    except KeyboardInterrupt:
        sitl.close()
        stats = sitl.stats
    print(json.dumps(stats))
    return 0
