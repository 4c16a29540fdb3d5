"""Time the benchmark's paper suite (16 settings x trials, 2-minute episodes) for one or more methods.

    python benchmarks/bench_suite.py --methods no-avoid,oracle --out results/paper [--trials 10] [--duration 120]

Prints each run's one-line summary, the wall time per method, writes OUT/<method>/<setting>/ run folders,
OUT/suite.json and OUT/tables.md (all methods beside the paper), and ends with one JSON line. Numbers measured
while other jobs share the machine's 2 cores are noisy.
"""

from __future__ import annotations

import argparse
import json
import os
import time

from fly360.bench.suites import run_suite
from fly360.bench.tables import write_tables


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--methods", default="no-avoid")
    ap.add_argument("--checkpoints", default=None)
    ap.add_argument("--suite", default="paper")
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--out", default="results/bench-suite")
    args = ap.parse_args()
    per_method, runs = {}, []
    for method in args.methods.split(","):
        start = time.perf_counter()
        doc = run_suite(args.suite, args.out, checkpoints=args.checkpoints, methods=[method],
                        trials=args.trials, seed=args.seed, duration=args.duration)  # fmt: skip
        wall = time.perf_counter() - start
        runs += doc["runs"]
        steps = sum(r["spec"]["duration"] * 15 for r in doc["runs"])
        per_method[method] = {"wall_s": round(wall, 1), "settings": len(doc["runs"]),
                              "batched_steps_per_s": round(steps / wall, 1)}  # fmt: skip
        print(f"{method}: {len(doc['runs'])} settings x {args.trials} trials in {wall:.1f} s", flush=True)
    combined = {**doc, "methods": args.methods.split(","), "runs": runs,
                "wall_s": sum(m["wall_s"] for m in per_method.values())}  # fmt: skip
    with open(os.path.join(args.out, "suite.json"), "w") as f:  # every method's runs in one document
        json.dump(combined, f, indent=1)
    write_tables(combined, os.path.join(args.out, "tables.md"))
    print(
        json.dumps(
            {
                "bench": "suite",
                "suite": args.suite,
                "trials": args.trials,
                "duration": args.duration,
                "cpus": os.cpu_count(),
                "load_avg_1m": round(os.getloadavg()[0], 2),
                "methods": per_method,
            }
        )
    )


if __name__ == "__main__":
    main()
