"""How does a policy get hit in the benchmark? The drone's motion relative to the sphere at each contact.

    python bench/contact_geometry.py weights/fly360 --seeds 0,1,2,3
    python bench/contact_geometry.py runs/X/checkpoint/policy --task hover --env park --objects 3 --speed 2.5

Runs the benchmark setting (``fly360.bench.protocol.run``, the same trials as ``fly360 bench``) for each seed
and looks at every contact onset (the first step of each run of in-collision steps). For the launched sphere
nearest to the drone there it reports the drone's velocity component along the sphere's direction of
flight ("along", m/s): about the drone's speed when it flees straight ahead of the sphere, about 0 when it
moves sideways out of its path, negative when it moves into it. Also the drone's speed, how many spheres
were within 2.5 m during the last second, and the distance from the hover point. A sphere thrown at
2.5 m/s catches a drone that flees at up to 2 m/s; a sideways step of half a metre clears it.
Ends with one JSON line (per-seed SR, contacts, and the median and shares of "along").
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from fly360.bench.metrics import contact_onsets
from fly360.bench.protocol import Run, Setting, run
from fly360.tasks import TaskSpec
from fly360.tasks.episode import RATE  # Hz, the benchmark's control rate

NEAR = 2.5  # m: "another sphere near" within this distance


def contacts(result: Run) -> list[dict[str, float]]:
    """One row per contact onset of ``result`` (its recorded ``hit``, ``p``, ``v``, ``goal`` and ``obstacles``)."""
    rec = result.record
    p, v, goal, spheres = rec["p"], rec["v"], rec["goal"], rec["obstacles"]
    rows = []
    for t, b in zip(*np.nonzero(contact_onsets(rec["hit"])), strict=True):
        k = int(np.argmin(np.linalg.norm(spheres[t, b] - p[t, b], axis=-1)))
        back = max(t - 3, 0)
        sphere_v = (spheres[t, b, k] - spheres[back, b, k]) * RATE / max(t - back, 1)
        direction = sphere_v / max(float(np.linalg.norm(sphere_v)), 1e-9)
        last_second = slice(max(t - int(RATE), 0), t + 1)
        near = (np.linalg.norm(spheres[last_second, b] - p[last_second, b, None], axis=-1) < NEAR).sum(-1)
        rows.append({
            "trial": int(b), "t": float(t / RATE), "along": float(v[t, b] @ direction),
            "speed": float(np.linalg.norm(v[t, b])), "sphere_speed": float(np.linalg.norm(sphere_v)),
            "spheres_near": int(near.max()), "from_hover_point": float(np.linalg.norm(p[t, b] - goal[t, b])),
        })  # fmt: skip
    return rows


def shares(rows: list[dict[str, float]]) -> dict[str, float]:
    """Median of "along" and of the drone's speed, and the shares of fleeing / sideways / into-the-path contacts."""
    if not rows:
        return {}
    along = np.array([r["along"] for r in rows])
    return {
        "along_median": round(float(np.median(along)), 3),
        "fleeing_share": round(float(np.mean(along > 1.0)), 3),
        "sideways_share": round(float(np.mean(abs(along) < 0.5)), 3),
        "into_share": round(float(np.mean(along < -0.5)), 3),
        "speed_median": round(float(np.median([r["speed"] for r in rows])), 3),
        "another_sphere_near_share": round(float(np.mean([r["spheres_near"] > 1 for r in rows])), 3),
    }  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint")
    ap.add_argument("--method", default="fly360")
    ap.add_argument("--seeds", default="0,1")
    ap.add_argument("--task", default="hover")
    ap.add_argument("--env", default="park")
    ap.add_argument("--objects", type=int, default=3)
    ap.add_argument("--speed", type=float, default=2.5)
    ap.add_argument("--trials", type=int, default=10)
    args = ap.parse_args()
    spec = TaskSpec(args.task, args.env, objects=args.objects, speed=args.speed)
    per_seed, rows = [], []
    for seed in (int(s) for s in args.seeds.split(",")):
        result = run(Setting(spec, method=args.method, checkpoint=args.checkpoint, trials=args.trials, seed=seed))
        found = contacts(result)
        rows += found
        per_seed.append({"seed": seed, "successes": result.summary["successes"], "contacts": len(found)})
        print(result.line(), flush=True)
    summary = {"checkpoint": args.checkpoint, "setting": result.setting.label(), "per_seed": per_seed,
               "successes": sum(s["successes"] for s in per_seed), "trials": args.trials * len(per_seed),
               "contacts": len(rows), **shares(rows)}  # fmt: skip
    if rows:
        print(f"{len(rows)} contacts: along the sphere's flight median {summary['along_median']:.2f} m/s, fleeing "
              f"(> 1 m/s) {summary['fleeing_share']:.0%}, sideways (|along| < 0.5) {summary['sideways_share']:.0%}, "
              f"into it (< -0.5) {summary['into_share']:.0%}; drone speed median {summary['speed_median']:.2f} m/s, "
              f"another sphere near in {summary['another_sphere_near_share']:.0%}")  # fmt: skip
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
