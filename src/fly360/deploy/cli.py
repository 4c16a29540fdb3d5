"""``fly360 fly`` (the deployment loop on a real or simulated vehicle) and ``fly360 sitl`` (the simulated one)."""

from __future__ import annotations

import argparse
import contextlib
import json

RUNTIMES = ("auto", "torch", "onnx")  # fly360 fly --runtime


def register(sub: argparse._SubParsersAction) -> None:
    from fly360.flags import (
        add_force,
        alias,
        finite_float,
        non_negative_float,
        non_negative_int,
        positive_float,
        positive_int,
    )
    from fly360.perception.backends import BACKENDS
    from fly360.scene.generators import EVAL_ENVS

    f = sub.add_parser("fly", help="fly a policy on a flight controller over MAVLink (PX4 offboard / ArduPilot guided)",
                       description="Panorama -> depth -> policy -> body-frame velocity + yaw setpoints, with "
                       "failsafes. See docs/deployment.md.")  # fmt: skip
    f.add_argument("--checkpoint", default=None,
                   help="policy checkpoint folder, or a shipped one's name (default: the shipped fly360)")  # fmt: skip
    f.add_argument("--exact-policy", action="store_true", help="run the fp32 network instead of the fast path")
    f.add_argument("--runtime", default="auto", choices=RUNTIMES,
                   help="policy runtime: onnx (the exported fp32 graph in onnxruntime, extra 'onnx'), torch (the "
                   "fast path unless --exact-policy), auto (the faster of the two at batch 1, timed at start-up; "
                   "torch without onnxruntime)")  # fmt: skip
    f.add_argument("--connect", default="udpin:0.0.0.0:14550", help="pymavlink connection string")
    f.add_argument("--baud", type=positive_int, default=57600, help="serial baud rate")
    f.add_argument("--mavsdk", action="store_true", help="send through MAVSDK instead of pymavlink (extra 'mavsdk')")
    f.add_argument("--autopilot", default="auto", choices=["auto", "px4", "ardupilot"],
                   help="flight stack (default: from its heartbeat)")  # fmt: skip
    f.add_argument("--camera", default="sitl:127.0.0.1:14660",
                   help="panorama source: sitl:HOST:PORT, camera:FRONT,BACK, video:FILE, dir:PATH")  # fmt: skip
    f.add_argument("--layout", default="dual-fisheye", choices=["dual-fisheye", "erp"], help="frame layout")
    f.add_argument("--fisheye-fov", type=positive_float, default=200.0, help="full field of view of each fisheye (deg)")
    f.add_argument("--source-fps", type=positive_float, default=15.0, help="playback rate of dir: sources")
    depth = f.add_argument("--depth", default="oracle", choices=BACKENDS,
                           help="depth backend: oracle (SITL truth, default), panodepth, unik3d")  # fmt: skip
    alias(f, "--backend", depth)
    f.add_argument("--depth-checkpoint", default=None, help="weights of the depth backend")
    height = f.add_argument("--depth-height", type=positive_int, default=None,
                            help="ERP height the depth backend runs at")  # fmt: skip
    alias(f, "--pano-height", height)
    f.add_argument("--goal", default="hover", help="hover | hover:X,Y,Z | path:FILE.json | follow:PORT")
    f.add_argument("--path-speed", type=positive_float, default=1.0, help="m/s along a path goal")
    f.add_argument("--follow-offset", default="0,0,0", help="goal = target + this offset (m, ENU)")
    f.add_argument("--yaw", default="hold", help="hold | DEGREES (ENU) | face:X,Y | target")
    f.add_argument("--rate", type=positive_float, default=15.0, help="control rate (Hz)")
    f.add_argument("--max-speed", type=positive_float, default=2.0,
                   help="target-velocity clip in the observation (m/s)")  # fmt: skip
    f.add_argument("--speed-limit", type=positive_float, default=3.0, help="clamp of the commanded speed (m/s)")
    f.add_argument("--accel-limit", type=positive_float, default=4.0, help="clamp of the command's change (m/s^2)")
    f.add_argument("--geofence", default=None, help="box:X0,X1,Y0,Y1,Z0,Z1 or cylinder:CX,CY,R,Z0,Z1 (m, ENU)")
    f.add_argument("--frame-deadline", type=positive_float, default=0.3,
                   help="hold when no new panorama for this long (s)")  # fmt: skip
    f.add_argument("--state-deadline", type=positive_float, default=0.3, help="hold when telemetry is this old (s)")
    f.add_argument("--heartbeat-deadline", type=positive_float, default=3.0, help="stop sending after this long (s)")
    f.add_argument("--prime", action="store_true", help="PX4: stream holds before OFFBOARD so it can be entered")
    f.add_argument("--duration", type=positive_float, default=None, help="stop after this many seconds")
    f.add_argument("--log", default="fly.jsonl", help="fly log (JSON lines; draw it with fly360 replay)")
    add_force(f, "--log")
    f.add_argument("--threads", type=positive_int, default=1, help="CPU threads for perception and the policy")
    f.set_defaults(func=_fly)

    s = sub.add_parser("sitl", help="a simulated vehicle speaking MAVLink on local UDP, serving rendered panoramas",
                       description="Our dynamics and a scene behind a MAVLink vehicle; frames on TCP.")  # fmt: skip
    s.add_argument("--env", default="park", choices=EVAL_ENVS, help="procedural world (default park)")
    s.add_argument("--scene", default=None, metavar="FILE.json",
                   help="a scene file instead of --env (a world name here still works, as --env)")  # fmt: skip
    s.add_argument("--seed", type=non_negative_int, default=0, help="world seed (default 0)")
    s.add_argument("--host", default="127.0.0.1", help="address of the MAVLink and frame sockets")
    s.add_argument("--port", type=positive_int, default=14550, help="UDP port fly360 fly listens on")
    s.add_argument("--frame-port", type=non_negative_int, default=14660, help="TCP port of the frame stream")
    s.add_argument("--autopilot", default="px4", choices=["px4", "ardupilot"], help="flight stack to imitate")
    s.add_argument("--mode", default=None, help="initial mode (default OFFBOARD / GUIDED)")
    s.add_argument("--objects", type=non_negative_int, default=3, help="spheres thrown at the vehicle")
    speed = s.add_argument("--speed", type=non_negative_float, default=2.5, help="thrown sphere speed (m/s)")
    alias(s, "--obstacle-speed", speed)
    radius = s.add_argument("--radius", type=positive_float, default=0.3, help="thrown sphere radius (m)")
    alias(s, "--obstacle-radius", radius)
    s.add_argument("--camera-size", type=positive_int, default=96, help="pixels per fisheye image")
    s.add_argument("--camera-rate", type=positive_float, default=15.0, help="frames per second")
    s.add_argument("--telemetry-rate", type=positive_float, default=30.0, help="telemetry messages per second")
    s.add_argument("--start", type=finite_float, nargs=3, default=None, metavar=("X", "Y", "Z"),
                   help="start position (m, ENU; default a free spawn point)")  # fmt: skip
    s.add_argument("--stall", action="append", default=[], metavar="AT:FOR",
                   help="camera stall: no frames from AT s for FOR s (repeatable)")  # fmt: skip
    s.add_argument("--no-randomize", action="store_true", help="nominal dynamics: no wind, drag spread, noise")
    s.add_argument("--duration", type=positive_float, default=None, help="stop after this many seconds")
    s.add_argument("--log", default=None, help="collision log (JSON lines)")
    add_force(s, "--log")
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


def load_policy(checkpoint: str | None, fast: bool, runtime: str = "torch", threads: int = 1):
    """The policy of ``checkpoint`` (default: the shipped ``fly360``) in the runtime asked for.

    ``runtime`` (``fly360 fly --runtime``): ``"torch"`` the fast path unless ``fast`` is false; ``"onnx"``
    onnxruntime (:func:`onnx_policy`); ``"auto"`` the faster of the two at batch 1 (:func:`faster`)."""
    from fly360.errors import Fly360Error
    from fly360.policies import load
    from fly360.shipped import resolve_checkpoint, shipped

    policy = load(resolve_checkpoint(checkpoint) if checkpoint else shipped("fly360"))
    runner = onnx_policy(policy, runtime, threads)
    if runtime == "onnx":
        return runner
    if fast:
        from fly360.policies.inference import optimize_for_inference

        try:
            policy = optimize_for_inference(policy)
        except Fly360Error:
            pass  # a network without a fast path runs as trained
    return policy if runner is None else faster(runner, policy)


def faster(*policies, steps: int = 24):
    """The policy with the lowest median batch-1 step time over ``steps`` recurrent steps (after a warm-up):
    onnxruntime wins for the shipped 16x32-pooled ``fly360``, the torch fast path for the paper-size network."""
    import statistics
    import time

    import torch

    from fly360.policies.export import check_sequence

    best, best_ms = policies[0], float("inf")
    for policy in policies:
        images, obs = check_sequence(policy, steps + 3)
        state, times = policy.initial_state(1, torch.device("cpu"), torch.float32), []
        with torch.no_grad():
            for i in range(steps + 3):
                t0 = time.perf_counter()
                _, state = policy(images[i], obs[i], state)
                if i >= 3:
                    times.append(time.perf_counter() - t0)
        ms = 1e3 * statistics.median(times)
        if ms < best_ms:
            best, best_ms = policy, ms
    return best


def onnx_policy(policy, runtime: str, threads: int = 1):
    """``policy`` in onnxruntime (:class:`fly360.policies.onnx_runner.OnnxPolicy`: exported to a temporary file,
    checked against torch over 4 steps, ``threads`` CPU threads, sequential), or None to run it in torch.

    ``"onnx"``: any failure (onnxruntime missing, a network without ONNX support, a mismatch) is an error.
    ``"auto"``: onnx where onnx and onnxruntime are installed; a failure prints a one-line note, then None.
    ``"torch"``: None."""
    from fly360.errors import Fly360Error

    if runtime not in RUNTIMES:
        raise Fly360Error(f"--runtime must be one of {', '.join(RUNTIMES)}, got {runtime!r}")
    if runtime == "torch":
        return None
    from fly360.policies import onnx_runner

    if runtime == "auto" and not onnx_runner.onnx_available():
        return None
    try:
        return onnx_runner.OnnxPolicy.from_policy(policy, threads=threads)
    except Fly360Error as e:
        if runtime == "onnx":
            raise
        print(f"fly360 fly: {e}; running the policy in torch", flush=True)
        return None


def runtime_label(policy) -> str:
    """What runs ``policy``: onnxruntime, the torch fast path or the torch fp32 network."""
    from fly360.policies.inference import InferencePolicy
    from fly360.policies.onnx_runner import OnnxPolicy

    if isinstance(policy, OnnxPolicy):
        return f"onnxruntime ({policy.threads} thread{'s' if policy.threads > 1 else ''})"
    return "torch (fast path)" if isinstance(policy, InferencePolicy) else "torch (fp32)"


def _fly(args: argparse.Namespace) -> int:
    import numpy as np
    import torch

    from fly360.deploy.goals import Yaw, parse_goal
    from fly360.deploy.log import FlyLog
    from fly360.deploy.perception import Perception
    from fly360.deploy.runtime import Decision, FlightLoop, FlyConfig
    from fly360.deploy.safety import Deadlines, Limits, parse_geofence
    from fly360.deploy.sources import open_source
    from fly360.runs.folders import check_output

    check_output(args.log, force=args.force, flag="--log")
    torch.set_num_threads(max(1, args.threads))
    config = FlyConfig(
        rate=args.rate, autopilot=args.autopilot, limits=Limits(args.speed_limit, args.accel_limit),
        deadlines=Deadlines(args.frame_deadline, args.state_deadline, args.heartbeat_deadline),
        fence=parse_geofence(args.geofence), max_speed=args.max_speed, prime=args.prime, duration=args.duration,
    )  # fmt: skip
    policy = load_policy(args.checkpoint, not args.exact_policy, args.runtime, args.threads)
    spec = policy.spec
    if spec.rig != "erp":
        from fly360.errors import Fly360Error

        raise Fly360Error(f"fly360 fly needs an ERP-panorama policy; {policy.name!r} takes a {spec.rig} rig")
    print(f"fly360 fly: policy {policy.name} in {runtime_label(policy)}", flush=True)
    perception = Perception(args.depth, spec.height, spec.width, checkpoint=args.depth_checkpoint,
                            fisheye_fov=args.fisheye_fov, pano_height=args.depth_height)  # fmt: skip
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
    from fly360.runs.folders import check_output

    if args.log is not None:
        check_output(args.log, force=args.force, flag="--log")
    torch.set_num_threads(1)
    stalls = [tuple(_floats(s.replace(":", ","), 2, "--stall AT:FOR")) for s in args.stall]
    cfg = SitlConfig(
        scene=args.scene or args.env, seed=args.seed, host=args.host, port=args.port, frame_port=args.frame_port,
        autopilot=args.autopilot, mode=args.mode, objects=args.objects, obstacle_speed=args.speed,
        obstacle_radius=args.radius, camera_size=args.camera_size, camera_rate=args.camera_rate,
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
