"""Policy size and speed: parameter count, batch-1 decision latency and batched throughput on CPU.

    python benchmarks/policy_latency.py                 # every network + the fly360 padding variant, 1 thread
    python benchmarks/policy_latency.py --only fly360 --repeats 500
    python benchmarks/policy_latency.py --fast-path --repeats 960   # fly360 inference variants, interleaved

``fly360[fast]`` is :func:`fly360.policies.inference.optimize_for_inference` (deployment runtime only);
``fly360[onnx]`` is the exported fp32 step graph in onnxruntime (``--threads`` threads, sequential), as
``fly360 fly --runtime onnx`` runs it (:class:`fly360.policies.onnx_runner.OnnxPolicy`; left out with a note
where onnx/onnxruntime are not installed). The table ends with its ratio to ``fly360[fast]``, and
``--fast-path`` has an onnxruntime row and a ``med/fast`` column (ratio to the torch fast path's defaults).
``--fast-path`` compares ways of speeding up ``fly360`` against the fp32 network in the same run: the variants
take turns, one 16-step flight each, so a load change on the shared machine hits every variant alike; each row
reports its median/min ratio to the fp32 baseline and its action error over a park-scene flight (network
rescaled to unit activations and 2 m/s action RMS, see ``rescale_to_unit_activations``).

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
import warnings
from collections.abc import Callable

import torch
from torch import nn

from fly360.policies import OBS_DIM, Policy, build, list_policies
from fly360.policies.export import _Step  # the step graph that ONNX export traces
from fly360.policies.inference import (
    bf16_packing_supported,
    bf16_supported,
    optimize_for_inference,
    park_sequence,
    rescale_to_unit_activations,
    rollout,
)
from fly360.policies.onnx_runner import OnnxPolicy, onnx_available

VARIANTS = {
    "fly360[padding=none]": ("fly360", {"padding": "none"}),
    "fly360[fast]": ("fly360", {"fast": True}),
    "fly360[onnx]": ("fly360", {"onnx": True}),
    # the quick preset's size, as the shipped weights/fly360 (input pooled by 4, hidden 128)
    "fly360[quick,fast]": ("fly360", {"pool": 4, "hidden": 128, "fast": True}),
    "fly360[quick,onnx]": ("fly360", {"pool": 4, "hidden": 128, "onnx": True}),
}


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
    overrides = dict(overrides)
    fast, onnx = overrides.pop("fast", False), overrides.pop("onnx", False)
    model = build(name, **overrides).eval()
    model = optimize_for_inference(model) if fast else model
    model = OnnxPolicy.from_policy(model, threads=torch.get_num_threads()) if onnx else model
    row: dict = {"network": name, "overrides": overrides, "fast": fast, "params": model.num_parameters()}
    row["runtime"] = "onnxruntime" if onnx else "torch"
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


def _jit_frozen(policy: Policy) -> Callable:
    """``torch.jit.trace`` + ``freeze`` + ``optimize_for_inference`` (SphereConv traces as its gather path)."""
    example = (torch.zeros(1, *policy.spec.depth_shape), torch.zeros(1, OBS_DIM), *policy.initial_state(1))
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        graph = torch.jit.optimize_for_inference(torch.jit.freeze(torch.jit.trace(_Step(policy).eval(), example)))

    def run(depth: torch.Tensor, obs: torch.Tensor, state: tuple) -> tuple:
        action, *new_state = graph(depth, obs, *state)
        return action, tuple(new_state)

    return run


def _quantize_dynamic(policy: Policy) -> Callable:
    """Stock dynamic int8 quantisation of every ``nn.Linear`` (activations quantised per call, per tensor)."""
    fresh = build(policy.name, **policy.overrides).eval()
    fresh.load_state_dict(policy.state_dict())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # torch.ao.quantization is deprecated in favour of torchao
        return torch.ao.quantization.quantize_dynamic(fresh, {nn.Linear}, dtype=torch.qint8)


def _channels_last(policy: Policy) -> Callable:
    fresh = build(policy.name, **policy.overrides).eval()
    fresh.load_state_dict(policy.state_dict())
    fresh = fresh.to(memory_format=torch.channels_last)
    return lambda d, o, s: fresh(d.contiguous(memory_format=torch.channels_last), o, s)


DTYPE = {"fp32": "float32", "fp16": "float16", "bf16": "bfloat16", "int8": "int8"}
FAST_PATH: dict[str, Callable[[Policy], Callable]] = {
    "eager fp32 (baseline)": lambda p: p,
    "eager, channels_last": _channels_last,
    "eager, quantize_dynamic int8 Linear": _quantize_dynamic,
    "jit trace+freeze": _jit_frozen,
    **{
        f"fast: conv {c}, proj {p}" + (" (default)" if (c, p) == ("bf16", "int8") else ""): (
            lambda pol, c=c, p=p: optimize_for_inference(pol, DTYPE[c], DTYPE[p])
        )
        for c in ("fp32", "bf16")
        for p in ("fp32", "fp16", "bf16", "int8")
        if "bf16" not in (c, p) or bf16_packing_supported()  # oneDNN packs no bf16 weights on an AVX2-only CPU
    },
}


def _onnxruntime(policy: Policy) -> Callable:
    """The exported fp32 step graph in onnxruntime, as ``fly360 fly --runtime onnx`` runs it."""
    return OnnxPolicy.from_policy(policy, threads=torch.get_num_threads())


if onnx_available():
    FAST_PATH["onnxruntime, fp32 graph"] = _onnxruntime


def fast_path(repeats: int, steps: int = 16) -> list[dict]:
    """Interleaved batch-1 timing of every :data:`FAST_PATH` variant of ``fly360`` on a park-scene flight."""
    torch.manual_seed(0)
    policy = build("fly360").eval()
    depth, obs = park_sequence(policy, steps)
    rescale_to_unit_activations(policy, depth, obs)
    reference, _ = rollout(policy, depth, obs)
    runs = {label: make(policy) for label, make in FAST_PATH.items()}
    rows = {label: {"label": label, "wall": [], "cpu": []} for label in runs}
    with torch.inference_mode():
        for label, run in runs.items():
            state, actions = policy.initial_state(1), []
            for d, o in zip(depth, obs, strict=True):
                a, state = run(d, o, state)
                actions.append(a)
            err = (torch.stack(actions) - reference).abs()
            rows[label] |= {"action_err_max": err.max().item(), "action_err_mean": err.mean().item()}
        for block in range(1 + -(-repeats // steps)):  # block 0 is the warm-up
            for label, run in runs.items():  # one flight per variant in turn: same load, warm caches
                state = policy.initial_state(1)
                for d, o in zip(depth, obs, strict=True):
                    t0, c0 = time.perf_counter(), time.thread_time()
                    _, state = run(d, o, state)
                    if block:
                        rows[label]["cpu"].append(time.thread_time() - c0)
                        rows[label]["wall"].append(time.perf_counter() - t0)
    base = statistics.median(rows["eager fp32 (baseline)"]["wall"])
    base_min = min(rows["eager fp32 (baseline)"]["wall"])
    fast_label = f"fast: conv {'bf16' if bf16_supported() else 'fp32'}, proj int8"  # optimize_for_inference's defaults
    fast = statistics.median(next(r["wall"] for label, r in rows.items() if label.startswith(fast_label)))
    for row in rows.values():
        wall, cpu = row.pop("wall"), row.pop("cpu")
        row["median_ms"], row["min_ms"] = statistics.median(wall) * 1e3, min(wall) * 1e3
        row["cpu_median_ms"] = statistics.median(cpu) * 1e3
        row["median_ratio"], row["min_ratio"] = statistics.median(wall) / base, min(wall) / base_min
        row["fast_ratio"] = statistics.median(wall) / fast
    return list(rows.values())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", nargs="*", help="networks to run (registry names or variant labels)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=300, help="batch-1 calls timed per network")
    ap.add_argument("--batch-repeats", type=int, default=3, help="calls timed per network at batch 32 / 256")
    ap.add_argument("--batches", type=int, nargs="*", default=[32, 256])
    ap.add_argument("--fast-path", action="store_true", help="only the interleaved fly360 inference-variant table")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    if args.fast_path:
        rows = fast_path(args.repeats)
        cols = ("median", "min", "cpu", "med/fp32", "min/fp32", "med/fast", "err max", "err mean")
        print(f"{'fly360 variant':<46}" + "".join(f" {c:>8}" for c in cols))
        keys = ("median_ms", "min_ms", "cpu_median_ms", "median_ratio", "min_ratio", "fast_ratio")
        for r in rows:
            ms = "".join(f" {r[k]:>8.2f}" for k in keys)
            print(f"{r['label']:<46}{ms} {r['action_err_max']:>8.1e} {r['action_err_mean']:>8.1e}")
        print(
            json.dumps(
                {
                    "bench": "policy_latency_fast_path",
                    "threads": args.threads,
                    "torch": torch.__version__,
                    "results": rows,
                }
            )
        )
        return
    jobs = {n: (n, {}) for n in list_policies()} | VARIANTS
    if args.only:
        unknown = set(args.only) - set(jobs)
        if unknown:
            ap.error(f"unknown network(s) {sorted(unknown)}; choose from {list(jobs)}")
        jobs = {k: v for k, v in jobs.items() if k in args.only}
    if not onnx_available() and any(k.endswith("onnx]") for k in jobs):
        print("fly360[*onnx] left out: onnx and onnxruntime are not both installed (pip install 'fly360[onnx]')")
        jobs = {k: v for k, v in jobs.items() if not k.endswith("onnx]")}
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
    by_label = {r["label"]: r for r in rows}
    for label in [k for k in by_label if k.endswith("onnx]") and k[: -len("onnx]")] + "fast]" in by_label]:
        onnx, fast = by_label[label], by_label[label[: -len("onnx]")] + "fast]"]
        onnx["vs_fast"] = {"latency_ratio": onnx["latency_ms_median"] / fast["latency_ms_median"]}
        text = f"b1 median latency {onnx['latency_ms_median']:.2f} / {fast['latency_ms_median']:.2f} ms = "
        text += f"{onnx['vs_fast']['latency_ratio']:.2f}x"
        for b in args.batches:
            key = f"throughput_b{b}_per_s"
            onnx["vs_fast"][key] = onnx[key] / fast[key]
            text += f", b{b} throughput {onnx['vs_fast'][key]:.2f}x"
        print(f"{label} vs {fast['label']} (torch fast path): {text}")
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
