"""Training-iteration throughput and where the time goes, for the ``quick`` and ``paper`` presets on CPU.

Prints iterations/s, drone-steps/s (episodes x control steps per second) and the share of an iteration
spent in each part: episode sampling (world generation), rendering, depth encoding (with the per-pixel
depth noise), the rest of the simulation + losses, the network's forward and backward passes, and the
optimiser. The design target is simulation + rendering + losses under 15% of an iteration. The rest of the
simulation + losses is split further (``sim_parts``: dynamics, thrown spheres, observation, clearance, loss,
dt draw, scene motion, target velocity, and what none of them covers), forward passes only: their backward is
inside the network's backward, which autograd runs as one pass. On CPU one more iteration, profiled, splits that
pass by the forward op behind each node (``sim_backward_share``; ``sim_render_loss_share_with_backward`` adds it
to the first figure). Also printed:
the share the policy's input alone takes (worlds, rendering and encoding: what is left if the rest of the
simulation cost nothing), a floor under the first figure for the preset's image size and noise.

Also measures the autograd memory a rollout keeps per drone-step (bytes saved for backward), with and
without gradient checkpointing, and extrapolates it to the paper's batch of 64 x 600 steps, and the
``quick`` network's forward + backward with SphereConv sampled by gathers (the GPU path) against the CPU
path's CSR product, interleaved.

The paper preset is run with a smaller batch and shorter rollouts on CPU (``--paper-batch``,
``--paper-steps``; per-drone-step figures do not depend much on either), and without gradient
checkpointing for the timing (checkpointing re-runs the forward pass inside backward). Timings on a
shared machine are noisy. Ends with one JSON line.

With ``--device cuda`` both presets run on the GPU with the torch ray caster (the ``paper`` preset's own
renderer), the timers synchronise the device, and the ``paper`` run also reports the peak GPU memory of a
training iteration with the preset's gradient checkpointing, and the wall-clock its full schedule
(``iterations`` x ``rollout_steps``) would take at the measured pace (the rollout's cost is linear in its
length). ``scripts/gpu-check.sh`` runs it that way.

    python benchmarks/train_step.py [--iterations 3] [--paper-batch 8] [--paper-steps 20] [--device cpu|cuda]
"""

from __future__ import annotations

import argparse
import bisect
import json
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch
from torch.profiler import ProfilerActivity, profile, record_function

import fly360.control as control_mod
import fly360.train.rollout as rollout_mod
import fly360.train.trainer as trainer_mod
from fly360.control import Situation
from fly360.runs.threads import set_threads
from fly360.scene.primitives import SceneBatch
from fly360.sim.launcher import Launcher
from fly360.train.config import preset
from fly360.train.episodes import sample_episodes, to_device
from fly360.train.rollout import run_rollout
from fly360.train.trainer import Trainer, build_policy

# module- and class-level functions timed as parts of an iteration: (owner, attribute, part)
INPUT_PARTS = ((trainer_mod, "sample_episodes", "episodes"), (control_mod, "encode_depth", "encode_depth"))
# the parts of "sim_and_losses" timed on their own; forward calls only
SIM_PARTS = (
    (rollout_mod, "step", "dynamics"),
    (Launcher, "update", "thrown_spheres"),
    (Situation, "observation", "observation"),
    (rollout_mod, "batched_clearance", "clearance"),
    (rollout_mod, "rollout_loss", "loss"),
    (rollout_mod, "sample_dt", "dt_draw"),
    (SceneBatch, "moved", "scene_motion"),
    (rollout_mod, "target_velocity", "target_velocity"),
)


def synchronizer(device: str):
    """A function that waits for the device's queued work (a no-op on the CPU), for timers around async calls."""
    return torch.cuda.synchronize if device == "cuda" else (lambda: None)


class Timers:
    """Wall-clock per named part. A timed call inside another timed call counts for the outer one only, so
    the parts never overlap and their sum is at most the wall-clock."""

    def __init__(self, device: str = "cpu") -> None:
        self.total: dict[str, float] = defaultdict(float)
        self.in_backward = False
        self.depth = 0
        self.sync = synchronizer(device)

    def wrap(self, name: str, fn, skip_in_backward: bool = False):
        def timed(*args, **kwargs):
            if (skip_in_backward and self.in_backward) or self.depth:
                return fn(*args, **kwargs)
            self.sync()
            self.depth += 1
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.sync()
                self.total[name] += time.perf_counter() - t0
                self.depth -= 1

        return timed


def measure(name: str, iterations: int, device: str = "cpu", **changes) -> dict:
    """One preset's training iterations, timed by part (see the module docstring)."""
    backend = "torch" if device == "cuda" else "cpu"
    cfg = preset(name, "fly360", device=device, render_backend=backend, val_every=0, iterations=1000,
                 grad_checkpoint=False, threads=1, **changes)  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        tr = Trainer(cfg, Path(tmp) / "run")
        timers = Timers(device)
        sync = timers.sync
        tr.controller.perceive = timers.wrap("render", tr.controller.perceive)
        tr.policy.forward = timers.wrap("network_forward", tr.policy.forward, skip_in_backward=True)
        tr.optimizer.step = timers.wrap("optimizer", tr.optimizer.step)
        patches = [*INPUT_PARTS, *((owner, attr, f"sim:{part}") for owner, attr, part in SIM_PARTS)]
        originals = [(owner, attr, owner.__dict__[attr]) for owner, attr, _ in patches]
        for owner, attr, part in patches:
            setattr(owner, attr, timers.wrap(part, owner.__dict__[attr]))
        original_backward = torch.Tensor.backward

        def backward(self, *a, **k):
            timers.in_backward = True
            sync()
            t0 = time.perf_counter()
            try:
                return original_backward(self, *a, **k)
            finally:
                sync()
                timers.total["network_backward"] += time.perf_counter() - t0
                timers.in_backward = False

        torch.Tensor.backward = backward
        try:
            tr.train_iteration()  # warm-up (numba, allocator, CUDA kernels)
            timers.total.clear()
            sync()
            t0 = time.perf_counter()
            for _ in range(iterations):
                tr.train_iteration()
            sync()
            wall = time.perf_counter() - t0
        finally:
            torch.Tensor.backward = original_backward
            for owner, attr, fn in originals:
                setattr(owner, attr, fn)
        timed = dict(timers.total)
        outside = backward_outside_network(tr) if device == "cpu" else None
    parts = {k: v for k, v in timed.items() if not k.startswith("sim:")}
    sim_parts = {k[4:]: v for k, v in timed.items() if k.startswith("sim:")}
    parts["sim_and_losses"] = wall - sum(parts.values())
    sim_parts["other"] = parts["sim_and_losses"] - sum(sim_parts.values())
    shares = {k: round(v / wall, 4) for k, v in sorted(parts.items())}
    inputs = shares["episodes"] + shares["render"] + shares["encode_depth"]
    overhead = inputs + shares["sim_and_losses"]
    return {
        "preset": name, "device": device, "batch": cfg.batch_size, "rollout_steps": cfg.rollout_steps,
        "policy": cfg.policy_overrides or "paper (64x128, hidden 256)", "iterations": iterations,
        "iterations_per_s": round(iterations / wall, 4),
        "drone_steps_per_s": round(iterations * cfg.batch_size * cfg.rollout_steps / wall, 1),
        "shares": shares, "sim_parts": {k: round(v / wall, 4) for k, v in sorted(sim_parts.items())},
        "sim_render_loss_share": round(overhead, 4),
        "input_only_share": round(inputs / (1.0 - shares["sim_and_losses"]), 4),
        **({} if outside is None else {
            "sim_backward_share": round(outside * shares["network_backward"], 4),
            "sim_render_loss_share_with_backward": round(overhead + outside * shares["network_backward"], 4),
        }),
    }  # fmt: skip


_NET_LABEL = "fly360.policy.forward"
_BACKWARD_NODE = "autograd::engine::evaluate_function"


def backward_outside_network(tr: Trainer) -> float:
    """The part of one training iteration's backward pass spent outside the network: in the autograd nodes of the
    dynamics, observation and losses (CPU only).

    From the profiler: every backward node carries the sequence number of the forward op that recorded it, and a
    forward op is the network's if it ran inside ``policy.forward``; nodes without one (the parameters' gradient
    accumulation) count as the network's. The profiler's cost per event weighs most on the simulation's many
    small nodes, so the figure errs high.
    """
    forward = tr.policy.forward

    def labelled(*args, **kwargs):
        with record_function(_NET_LABEL):
            return forward(*args, **kwargs)

    tr.policy.forward = labelled
    try:
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            tr.train_iteration()
    finally:
        tr.policy.forward = forward
    events = sorted(prof.events(), key=lambda e: e.time_range.start)
    spans = [(e.time_range.start, e.time_range.end) for e in events if e.name == _NET_LABEL]
    starts = [start for start, _ in spans]

    def in_network(t: float) -> bool:
        i = bisect.bisect_right(starts, t) - 1
        return i >= 0 and t <= spans[i][1]

    in_net: dict[int, bool] = {}  # forward op's sequence number -> recorded by the network
    seconds = {True: 0.0, False: 0.0}
    for e in events:
        if e.name.startswith(_BACKWARD_NODE):
            seconds[in_net.get(e.sequence_nr, True)] += e.time_range.elapsed_us()
        elif e.sequence_nr >= 0:
            in_net.setdefault(e.sequence_nr, in_network(e.time_range.start))
    total = seconds[True] + seconds[False]
    return seconds[False] / total if total > 0 else 0.0


def paper_on_gpu(batch: int, steps: int) -> dict:
    """Peak GPU memory of one ``paper`` training iteration of ``batch`` x ``steps`` with the preset's gradient
    checkpointing, and the full schedule's wall-clock extrapolated from that iteration's pace."""
    full = preset("paper", "fly360")
    cfg = preset("paper", "fly360", val_every=0, batch_size=batch, rollout_steps=steps)
    with tempfile.TemporaryDirectory() as tmp:
        tr = Trainer(cfg, Path(tmp) / "run")
        tr.train_iteration()  # warm-up
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
        t0 = time.perf_counter()
        tr.train_iteration()
        torch.cuda.synchronize()
        wall = time.perf_counter() - t0
    per_iteration = wall * (full.batch_size / batch) * (full.rollout_steps / steps)
    return {
        "batch": batch, "rollout_steps": steps, "grad_checkpoint": cfg.grad_checkpoint,
        "peak_memory_gib": round(torch.cuda.max_memory_allocated() / 2**30, 3), "iteration_s": round(wall, 3),
        "full_iteration_s_estimate": round(per_iteration, 2),
        "full_run_hours_estimate": round(per_iteration * full.iterations / 3600, 2),
        "full_schedule": {"batch": full.batch_size, "rollout_steps": full.rollout_steps, "iterations": full.iterations},
    }  # fmt: skip


def saved_bytes_per_drone_step(checkpoint: bool, steps: int = 6, batch: int = 2) -> float:
    """Bytes autograd keeps for backward per (episode x step) of the paper network's rollout."""
    cfg = preset("paper", "fly360", device="cpu", render_backend="cpu", batch_size=batch, rollout_steps=steps)
    torch.manual_seed(0)
    policy = build_policy(cfg)
    from fly360.control import PolicyController, RenderSettings
    from fly360.sim import SimConfig

    ctl = PolicyController(policy, RenderSettings())
    ctl.checkpoint = checkpoint
    ep = to_device(sample_episodes(cfg, np.random.default_rng(0), list(range(batch)), max_steps=steps), "cpu")
    seen: dict[int, int] = {}

    def pack(t: torch.Tensor):
        if t.layout == torch.sparse_csr:  # the SphereConv sampling matrix (a constant: counted once)
            parts = (t.values(), t.crow_indices(), t.col_indices())
            seen[id(t)] = sum(x.untyped_storage().nbytes() for x in parts)
            return t
        key = t.untyped_storage().data_ptr()
        seen[key] = max(seen.get(key, 0), t.untyped_storage().nbytes())
        return t

    total = 0.0

    def backward(loss: torch.Tensor) -> None:
        nonlocal total
        total = float(sum(seen.values()))

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        run_rollout(ctl, ep, SimConfig(), steps, generator=torch.Generator().manual_seed(0), backward=backward)
    if checkpoint:  # the checkpoint keeps each step's inputs itself (not seen by the hooks)
        c, h, w = policy.spec.depth_shape
        total += steps * batch * 4 * (c * h * w + 10 + policy.hidden)
    return total / (steps * batch)


def sphereconv_paths(repeats: int = 8, steps: int = 32) -> dict:
    """The ``quick`` network's forward + backward per rollout step (batch 16), SphereConv sampled by gathers
    (the GPU path) against one CSR product (the CPU path); the two take turns, so a load change hits both."""
    from fly360 import spherical as sphereconv

    cfg = preset("quick", "fly360")
    torch.manual_seed(0)
    policy = build_policy(cfg)
    batch = cfg.batch_size
    depth = torch.rand(steps, batch, *policy.spec.depth_shape)
    obs = torch.randn(steps, batch, policy.obs_proj.in_features)

    def rollout_ms() -> float:
        t0 = time.perf_counter()
        state = (torch.zeros(batch, policy.hidden),)
        actions = []
        for t in range(steps):
            action, state = policy.step(depth[t], obs[t], state)
            actions.append(action)
        torch.stack(actions).square().sum().backward()
        return (time.perf_counter() - t0) / steps * 1e3

    csr = sphereconv._use_sparse
    paths = {"gather": lambda x: False, "csr": csr}
    times: dict[str, list[float]] = {name: [] for name in paths}
    try:
        for _ in range(repeats + 1):  # the first round warms up
            for name, use_sparse in paths.items():
                sphereconv._use_sparse = use_sparse
                times[name].append(rollout_ms())
    finally:
        sphereconv._use_sparse = csr
    median = {name: float(np.median(t[1:])) for name, t in times.items()}
    return {"batch": batch, "ms_per_step": {k: round(v, 2) for k, v in median.items()},
            "csr_speedup": round(median["gather"] / median["csr"], 3)}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=3)
    ap.add_argument("--paper-batch", type=int, default=8)
    ap.add_argument("--paper-steps", type=int, default=20)
    ap.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    args = ap.parse_args()
    if args.device == "cuda" and not torch.cuda.is_available():
        raise SystemExit("--device cuda: no CUDA GPU is visible to torch")
    set_threads(1)
    results = [measure("quick", args.iterations, args.device)]
    results.append(measure("paper", max(1, args.iterations - 1), args.device, batch_size=args.paper_batch,
                           rollout_steps=args.paper_steps))  # fmt: skip
    for r in results:
        print(f"{r['preset']:6s} B={r['batch']:3d} T={r['rollout_steps']:4d}: {r['iterations_per_s']:.3f} it/s, "
              f"{r['drone_steps_per_s']:.0f} drone-steps/s, sim+render+losses {100 * r['sim_render_loss_share']:.1f}% "
              f"(input alone, the rest free: {100 * r['input_only_share']:.1f}%)  {r['shares']}\n"
              f"  sim + losses by part: {r['sim_parts']}")  # fmt: skip
        if "sim_backward_share" in r:
            print(f"  with their backward ({100 * r['sim_backward_share']:.1f}%, counted in network_backward above): "
                  f"sim+render+losses {100 * r['sim_render_loss_share_with_backward']:.1f}%")  # fmt: skip
    full = saved_bytes_per_drone_step(False)
    ckpt = saved_bytes_per_drone_step(True)
    drone_steps = 64 * 600
    memory = {
        "saved_bytes_per_drone_step_full": round(full),
        "saved_bytes_per_drone_step_checkpointed": round(ckpt),
        "paper_64x600_full_gib": round(full * drone_steps / 2**30, 2),
        "paper_64x600_checkpointed_gib": round(ckpt * drone_steps / 2**30, 2),
    }
    print(
        f"autograd memory per drone-step: {full / 1e6:.2f} MB full, {ckpt / 1e6:.3f} MB checkpointed -> paper "
        f"batch 64 x 600 steps: {memory['paper_64x600_full_gib']} GiB / {memory['paper_64x600_checkpointed_gib']} GiB"
    )
    out = {"bench": "train_step", "device": args.device, "results": results, "memory": memory}
    if args.device == "cuda":
        gpu = paper_on_gpu(args.paper_batch, args.paper_steps)
        print(f"paper on {torch.cuda.get_device_name()}: B={gpu['batch']} T={gpu['rollout_steps']} with gradient "
              f"checkpointing, peak {gpu['peak_memory_gib']} GiB, {gpu['iteration_s']} s per iteration -> the full "
              f"schedule ~{gpu['full_run_hours_estimate']} h")  # fmt: skip
        out["paper_gpu"] = gpu
    else:  # the CSR SphereConv is the CPU path only
        paths = sphereconv_paths()
        print(f"quick network forward + backward per step (B={paths['batch']}): {paths['ms_per_step']}, "
              f"CSR SphereConv {paths['csr_speedup']:.2f}x the gather path")  # fmt: skip
        out["sphereconv_paths"] = paths
    print(json.dumps(out))


if __name__ == "__main__":
    main()
