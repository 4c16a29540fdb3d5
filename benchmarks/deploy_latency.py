"""Deployment latency per stage on this machine, beside the paper's real-world table (P / D / C, ms).

    python benchmarks/deploy_latency.py [--repeats 200] [--threads 1]

* perception: one SITL-style frame (two 96 px fisheyes rendered in the park world + truth ERP depth 64x128) ->
  the policy's 64x128 depth through :class:`fly360.deploy.perception.Perception`: dual-fisheye stitching, the
  depth backend, min-pool downsampling. Backends: ``oracle`` (truth depth), ``panodepth`` (the checkpoint given
  with ``--panodepth``, else a network of the default architecture with fresh weights: same cost).
* decision: :class:`fly360.deploy.runtime.Decision` on the full-size fly360 network (64x128, hidden 256):
  observation from telemetry, depth encoding, one recurrent step; eager fp32 and the inference fast path.
* control: command filter (speed, acceleration, geofence) + FLU->FRD + one SET_POSITION_TARGET_LOCAL_NED
  packed and sent by pymavlink over loopback UDP.

Medians (and p90) over ``--repeats`` calls after a warm-up, wall clock, in this process with ``--threads``
torch threads. Ends with one JSON line.
"""

from __future__ import annotations

import argparse
import csv
import json
import platform
import socket
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from fly360.cameras import dual_fisheye_rig, erp_rig
from fly360.deploy.mavlink import MavlinkLink, Telemetry, autopilot_by_name
from fly360.deploy.perception import Perception
from fly360.deploy.runtime import Decision
from fly360.deploy.safety import Box, CommandFilter, Limits
from fly360.deploy.sources import Frame
from fly360.geometry import heading_to_world
from fly360.policies import build
from fly360.policies.inference import optimize_for_inference
from fly360.render import render
from fly360.scene.primitives import SceneBatch
from fly360.tasks.spec import TaskSpec, world

PAPER = Path(__file__).resolve().parents[2] / "shared" / "spec" / "paper-tables" / "real-world.csv"


def timed(fn, repeats: int, warmup: int = 10) -> dict:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    times.sort()
    return {"median_ms": statistics.median(times), "p90_ms": times[int(0.9 * len(times))], "min_ms": times[0]}


def sitl_frame(size: int = 96) -> Frame:
    scenes = SceneBatch.from_scenes([world(TaskSpec("hover", "park").resolved(), 0)])
    p, rot = torch.tensor([[0.0, 0.0, 1.5]]), torch.eye(3)[None]
    rgb = render(scenes, dual_fisheye_rig(size), p, rot, 30.0, rgb=True).rgb[0]
    depth = render(scenes, erp_rig(64, 128), p, rot, 30.0).depth[0, 0]
    return Frame(1, time.monotonic(), (rgb * 255 + 0.5).to(torch.uint8).numpy(), "dual-fisheye", None, depth.numpy())


def panodepth_backend(checkpoint: str | None):
    from fly360.perception.panodepth import PanoDepthBackend, PanoDepthNet, load_backend

    return (load_backend(checkpoint), "checkpoint") if checkpoint else (PanoDepthBackend(PanoDepthNet()), "fresh")


def control_stage(repeats: int) -> dict:
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    link = MavlinkLink(f"udpout:127.0.0.1:{sink.getsockname()[1]}")
    link._tel = Telemetry(system=1, component=1, yaw=0.3)
    ap = autopilot_by_name("px4")
    filt = CommandFilter(Limits(3.0, 4.0), Box((-50.0, -50.0, 0.0), (50.0, 50.0, 10.0)))
    u = torch.tensor([[1.0, 0.5, 0.1]])
    p = np.array([1.0, 2.0, 1.5])

    def control() -> None:
        v_world = heading_to_world(u, torch.tensor([0.3]))[0].double().numpy()
        v, _ = filt.apply(v_world, p, 1 / 15)
        link.send_velocity(v, 0.0, ap)

    try:
        return timed(control, repeats)
    finally:
        link.close()
        sink.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--panodepth", default=None, help="panodepth checkpoint directory (default: fresh weights)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    frame = sitl_frame()
    rows: dict[str, dict] = {}
    backend, kind = panodepth_backend(args.panodepth)
    for label, perceive in (("oracle", Perception("oracle", 64, 128)), (f"panodepth[{kind}]", Perception(backend))):
        rows[f"perception/{label}"] = timed(lambda p=perceive: p(frame), args.repeats)

    policy = build("fly360").eval()
    depth = Perception("oracle", 64, 128)(frame)
    tel = Telemetry(p=np.array([0.0, 0.0, 1.5]), v=np.array([0.3, 0.0, 0.0]), yaw=0.3)
    goal = np.array([1.0, 1.0, 1.5])
    for label, net in (("eager", policy), ("fast", optimize_for_inference(policy))):
        decide = Decision(net, 2.0, 0.2)
        decide.reset()
        rows[f"decision/{label}"] = timed(lambda d=decide: d(tel, goal, depth), args.repeats)
        x, obs, state = torch.zeros(1, 1, 64, 128), torch.zeros(1, 10), net.initial_state(1)
        with torch.inference_mode():
            step = lambda n=net, x=x, o=obs, s=state: n(x, o, s)  # noqa: E731
            rows[f"decision/{label} (network only)"] = timed(step, args.repeats)
    rows["control/pymavlink"] = control_stage(args.repeats)

    paper = list(csv.DictReader(line for line in PAPER.open() if not line.startswith("#"))) if PAPER.is_file() else []
    print(f"{'stage':32s} {'median ms':>10s} {'p90 ms':>8s}")
    for name, r in rows.items():
        print(f"{name:32s} {r['median_ms']:10.2f} {r['p90_ms']:8.2f}")
    for row in paper:
        print(f"paper {row['scenario']:26s} P {row['p_ms']} ms, D {row['d_ms']} ms, C {row['c_ms']} ms (onboard)")
    cpu = platform.processor() or platform.machine()
    print(json.dumps({"threads": args.threads, "repeats": args.repeats, "cpu": cpu, "stages": rows, "paper": paper}))


if __name__ == "__main__":
    main()
