"""Simulator throughput: env-steps/s of the batched drone model plus clearance, forward and forward+backward.

    python benchmarks/sim_step.py [--steps 60] [--repeats 3] [--device cpu] [--batches 32 256] [--threads 1 2]

Each environment flies in its own generated ``train`` scene (a few distinct seeds, tiled over the batch)
with moving obstacles advanced every step. One env-step = dynamics step + obstacle motion + clearance
(4 sub-steps) + approach speed. "forward+backward" rolls out ``--steps`` steps with actions that require
gradients, forms the training loss's collision terms, and back-propagates through the whole rollout.
"eval" is the no-grad step with collision response instead of the loss. Best of ``--repeats``; the cores
are shared, so the spread (worst/best) is printed too. Each figure is measured for every torch intra-op
thread count in ``--threads`` (on a busy 2-core machine one thread can be much faster than two: the
simulator's tensors are small and thread hand-offs dominate). Final line: one JSON object whose keys end
in ``_t{threads}``, plus the best over thread counts without the suffix.
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from fly360.scene.generators import generate
from fly360.scene.primitives import SceneBatch
from fly360.sim import SimConfig, clearance, reset, resolve_collisions, sample_dt, step

DISTINCT_SCENES = 8


def scene_batch(batch: int, device: str) -> tuple[SceneBatch, torch.Tensor]:
    """``batch`` environments (tiled from a few generated scenes) and a free spawn point for each."""
    scenes = [generate("train", seed) for seed in range(DISTINCT_SCENES)]
    tiled = [scenes[k % len(scenes)] for k in range(batch)]
    spawn = torch.tensor(
        [s.spawn_points[k // len(scenes) % len(s.spawn_points)] if s.spawn_points else (0.0, 0.0, 1.5)
         for k, s in enumerate(tiled)]
    )  # fmt: skip
    return SceneBatch.from_scenes(tiled, device=device), spawn.to(device)


def rollout(scenes: SceneBatch, p0: torch.Tensor, actions: torch.Tensor, cfg: SimConfig, mode: str) -> torch.Tensor:
    """Run ``actions.shape[0]`` steps; returns the loss (train) or the collision time (eval)."""
    gen = torch.Generator(device=p0.device).manual_seed(0)
    b = p0.shape[0]
    state = reset(p0, cfg, yaw=torch.zeros(b, device=p0.device), generator=gen)
    loss = torch.zeros((), device=p0.device)
    for k in range(actions.shape[0]):
        dt = sample_dt(b, cfg, generator=gen, device=p0.device)
        p_prev = state.p
        state = step(state, actions[k, :, :3], actions[k, :, 3:], None, dt, cfg, generator=gen)
        scenes = scenes.moved(dt)
        if mode == "eval":
            state = resolve_collisions(state, scenes, 0.15, p_prev=p_prev)
            continue
        cl = clearance(p_prev, state.p, scenes, substeps=4, dt=dt)
        d = cl.distance - 0.2
        v_to = cl.approach_speed(state.v).clamp_min(1.0)
        loss = loss + (torch.relu(1 - d) ** 2 * v_to).mean() + (torch.nn.functional.softplus(-32 * d) * v_to).mean()
    return state.collision_time.sum() if mode == "eval" else loss


def measure(batch: int, steps: int, repeats: int, device: str, mode: str) -> tuple[float, float]:
    scenes, p0 = scene_batch(batch, device)
    cfg = SimConfig()
    gen = torch.Generator(device=device).manual_seed(1)
    times = []
    for _ in range(repeats + 1):  # first run warms up
        actions = torch.randn(steps, batch, 6, generator=gen, device=device)
        actions.requires_grad_(mode == "backward")
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        if mode == "backward":
            rollout(scenes, p0, actions, cfg, "train").backward()
        else:
            with torch.no_grad():
                rollout(scenes, p0, actions, cfg, mode)
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        times.append(time.perf_counter() - t0)
    best, worst = min(times[1:]), max(times[1:])
    return batch * steps / best, worst / best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--batches", type=int, nargs="+", default=[32, 256])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    args = ap.parse_args()
    result: dict[str, object] = {
        "device": args.device,
        "steps": args.steps,
        "scene": f"train seeds 0..{DISTINCT_SCENES - 1}",
    }
    labels = {"forward": "forward", "backward": "fwd+bwd", "eval": "eval"}
    keys = {"forward": "forward", "backward": "forward_backward", "eval": "eval_collision"}
    print(f"{'threads':>7} {'batch':>6} {'mode':>9} {'env-steps/s':>12} {'spread':>7}")
    for threads in args.threads:
        torch.set_num_threads(threads)
        for b in args.batches:
            for mode in ("forward", "backward", "eval"):
                rate, spread = measure(b, args.steps, args.repeats, args.device, mode)
                print(f"{threads:>7} {b:>6} {labels[mode]:>9} {rate:>12.0f} {spread:>7.2f}")
                key = f"{keys[mode]}_env_steps_per_s_b{b}"
                result[f"{key}_t{threads}"] = round(rate, 1)
                result[f"{keys[mode]}_spread_b{b}_t{threads}"] = round(spread, 3)
                result[key] = max(float(result.get(key, 0.0)), round(rate, 1))
    print(json.dumps(result))


if __name__ == "__main__":
    main()
