"""Hover through the deployment loop against the simulated vehicle, in one process (real MAVLink on loopback).

    python benchmarks/deploy_sitl_hover.py --checkpoint weights/fly360 --duration 30 \
        --out docs/img/deploy-sitl-hover.png

The same as ``fly360 sitl`` in one terminal and ``fly360 fly`` in another, in one process
(``fly360.deploy.loopback``). Writes the fly log next to the picture and ends with one JSON line (loop counts,
the vehicle's stats, median latency per stage).
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

import torch

from fly360.deploy.cli import load_policy
from fly360.deploy.log import plot_fly_log, read_fly_log
from fly360.deploy.loopback import hover_in_sitl
from fly360.deploy.runtime import FlyConfig
from fly360.deploy.sitl import SitlConfig


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", default=None, help="policy checkpoint (default weights/fly360)")
    ap.add_argument("--scene", default="park")
    ap.add_argument("--objects", type=int, default=3)
    ap.add_argument("--obstacle-speed", type=float, default=2.5)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="deploy-sitl-hover.png")
    args = ap.parse_args()
    torch.set_num_threads(1)
    policy = load_policy(args.checkpoint, fast=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    log_path = out.with_suffix(".jsonl")
    vehicle = SitlConfig(scene=args.scene, seed=args.seed, objects=args.objects, obstacle_speed=args.obstacle_speed,
                         first_launch=(1.0, 3.0), log=str(out.with_suffix(".sitl.jsonl")))  # fmt: skip
    counts, sitl = hover_in_sitl(policy, vehicle, FlyConfig(duration=args.duration), log_path)
    plot_fly_log(log_path, out)
    flown = [r for r in read_fly_log(log_path) if r["type"] == "cycle" and r["status"] == "fly"]
    latency = {k: statistics.median(r["latency_ms"][k] for r in flown) for k in ("perception", "decision", "control")}
    print(json.dumps({"log": str(log_path), "picture": str(out), **counts, "vehicle": sitl.stats,
                      "median_latency_ms": latency}))  # fmt: skip


if __name__ == "__main__":
    main()
