"""Throughput of the teacher-student trainer: labelled drone-steps per second of data collection (the student
acting, the oracle labelling every step) and supervised samples per second of imitation training.

    python benchmarks/distill_step.py --method fly360 --episodes 256 --steps 50 --batch 128

Uses the ``distill`` preset of the method (its network, rig and input). Collection runs at beta 0 (every command
the student's, as in the last rounds). Prints a table and ends with one JSON line (CPU flags included).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time

import numpy as np
import torch

from fly360.runs.provenance import machine
from fly360.runs.threads import set_threads
from fly360.train.config import preset
from fly360.train.distill import Distiller


def measure(method: str, episodes: int, steps: int, batch: int, iterations: int, threads: int,
            pool: int | None = None) -> dict:  # fmt: skip
    set_threads(threads)
    with tempfile.TemporaryDirectory() as tmp:
        cfg = preset("distill", method, distill_steps=steps, batch_size=batch, val_every=0)
        if pool is not None:  # the input resolution lever: 1 = the full rendered input
            cfg = cfg.replace(policy_overrides={**cfg.policy_overrides, "pool": pool})
        d = Distiller(cfg, tmp)
        d.collect(0, episodes=min(episodes, 16), beta=0.0)  # warm-up: numba compilation, allocator
        t0 = time.perf_counter()
        data = d.collect(0, episodes=episodes, beta=0.0)
        collect_s = time.perf_counter() - t0
        d._add(0, data)
        rng = np.random.default_rng(0)
        batch_data, burn = d.sample_windows(rng)
        d.imitation_loss(batch_data, burn, None)["total"].backward()  # warm-up
        t0 = time.perf_counter()
        for _ in range(iterations):
            batch_data, burn = d.sample_windows(rng)
            d.optimizer.zero_grad(set_to_none=True)
            d.imitation_loss(batch_data, burn, torch.Generator().manual_seed(1))["total"].backward()
            d.optimizer.step()
        train_s = time.perf_counter() - t0
        samples = iterations * batch * (batch_data["obs"].shape[1] - burn)
    return {
        "method": method, "episodes": episodes, "steps": steps, "batch": batch, "threads": threads,
        "pool": d.pool, "parameters": d.policy.num_parameters(),
        "collect_labelled_steps_per_s": round(episodes * steps / collect_s, 1),
        "train_samples_per_s": round(samples / train_s, 1),
        "machine": machine(),
    }  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--method", default="fly360", help="policy registry name")
    ap.add_argument("--episodes", type=int, default=256, help="episodes collected at once (the batch)")
    ap.add_argument("--steps", type=int, default=50, help="control steps per collected episode")
    ap.add_argument("--batch", type=int, default=128, help="training windows per gradient step")
    ap.add_argument("--iterations", type=int, default=5, help="gradient steps timed")
    ap.add_argument("--threads", type=int, default=2, help="torch and numba threads")
    ap.add_argument("--pool", type=int, default=None, help="input pooling of the student (default: the preset's)")
    args = ap.parse_args()
    out = measure(args.method, args.episodes, args.steps, args.batch, args.iterations, args.threads, args.pool)
    print(f"collection: {out['collect_labelled_steps_per_s']:.0f} labelled drone-steps/s "
          f"({args.episodes} episodes, student acting, oracle labelling)")  # fmt: skip
    print(f"training:   {out['train_samples_per_s']:.0f} samples/s ({args.batch} windows per step)")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
