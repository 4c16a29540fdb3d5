"""Policy size and speed: parameter count, batch-1 decision latency and batched throughput on CPU.

    python bench/policy_latency.py                 # every network + the fly360 padding variant, 1 thread
    python bench/policy_latency.py --only fly360 --repeats 500

One decision = one recurrent step (encoded depth + 10-D observation + state -> action, new state), in
``torch.inference_mode`` after a warm-up; latency is the median over ``--repeats`` calls (wall clock, and the
calling thread's CPU time, which stays meaningful when other jobs share the core), throughput is decisions
per second at batch 32 and 256 (median of a few calls). Ends with one JSON line.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import torch

from fly360.policies import OBS_DIM, build, list_policies

VARIANTS = {"fly360[padding=none]": ("fly360", {"padding": "none"})}


def _time_calls(fn, repeats: int, warmup: int) -> tuple[list[float], list[float]]:
    """Wall-clock and calling-thread CPU seconds per call (CPU time is robust to sharing the core)."""
    for _ in range(warmup):
        fn()
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.thread_time()
        fn()
        cpu.append(time.thread_time() - c0)
        wall.append(time.perf_counter() - t0)
    return wall, cpu


def measure(name: str, overrides: dict, repeats: int, batches: tuple[int, ...], batch_repeats: int) -> dict:
    model = build(name, **overrides).eval()
    row: dict = {"network": name, "overrides": overrides, "params": model.num_parameters()}
    row["input"] = list(model.spec.depth_shape)
    with torch.inference_mode():
        for b in (1, *batches):
            depth = torch.randn(b, *model.spec.depth_shape)
            obs = torch.randn(b, OBS_DIM)
            state = model.initial_state(b)
            n, warm = (repeats, 20) if b == 1 else (batch_repeats, 1)
            times, cpu = _time_calls(lambda d=depth, o=obs, s=state: model(d, o, s), n, warm)
            med = statistics.median(times)
            if b == 1:
                row["latency_ms_median"] = med * 1e3
                row["latency_ms_p90"] = sorted(times)[int(0.9 * len(times))] * 1e3
                row["latency_ms_min"] = min(times) * 1e3  # best case: the least disturbed call
                row["cpu_ms_median"] = statistics.median(cpu) * 1e3
            else:
                row[f"throughput_b{b}_per_s"] = b / med
                row[f"cpu_throughput_b{b}_per_s"] = b / statistics.median(cpu)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", nargs="*", help="networks to run (registry names or variant labels)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=300, help="batch-1 calls timed per network")
    ap.add_argument("--batch-repeats", type=int, default=3, help="calls timed per network at batch 32 / 256")
    ap.add_argument("--batches", type=int, nargs="*", default=[32, 256])
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    jobs = {n: (n, {}) for n in list_policies()} | VARIANTS
    if args.only:
        unknown = set(args.only) - set(jobs)
        if unknown:
            ap.error(f"unknown network(s) {sorted(unknown)}; choose from {list(jobs)}")
        jobs = {k: v for k, v in jobs.items() if k in args.only}
    rows = []
    print(
        f"{'network':<22} {'params':>10} {'input':<10} {'b1 ms':>7} {'p90':>7} {'min':>7} {'cpu ms':>7}"
        + "".join(f" {'b' + str(b) + '/s':>9}" for b in args.batches)
    )
    for label, (name, overrides) in jobs.items():
        row = measure(name, overrides, args.repeats, tuple(args.batches), args.batch_repeats)
        row["label"] = label
        rows.append(row)
        tp = "".join(f" {row[f'throughput_b{b}_per_s']:>9.0f}" for b in args.batches)
        shape = "x".join(map(str, row["input"]))
        keys = ("latency_ms_median", "latency_ms_p90", "latency_ms_min", "cpu_ms_median")
        lat = " ".join(f"{row[k]:>7.2f}" for k in keys)
        print(f"{label:<22} {row['params']:>10,} {shape:<10} {lat}{tp}")
    summary = {
        "bench": "policy_latency",
        "threads": args.threads,
        "torch": torch.__version__,
        "cpu": platform.processor() or platform.machine(),
        "results": rows,
    }
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
