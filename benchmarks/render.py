"""Renderer throughput: numba CPU rasteriser vs brute-force torch, on a seeded 100-primitive scene.

    python benchmarks/render.py [--repeats 5] [--seconds 1.0]

Prints a table and a final JSON line (``erp_frames_per_s`` = ERP 64x128 depth at batch 256, plus every
other figure). Every environment of a batch gets its own camera pose in the same scene. Timings are
best-of-``repeats``; the spread (worst/best) and the CPU time per frame are reported too because the
cores are shared (2 free cores would give about ``2e6 / cpu_us_per_frame`` frames/s).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
import torch

from fly360.cameras import Rig, make_rig
from fly360.geometry import rpy_to_matrix
from fly360.render import render
from fly360.scene.primitives import Box, Cylinder, Plane, Scene, SceneBatch, Sphere

MAX_RANGE = 30.0


def clutter_scene(seed: int = 0, count: int = 100, extent: float = 25.0) -> Scene:
    """Pillars, spheres, boxes and bars scattered over a square (a stand-in for the training worlds)."""
    rng = np.random.default_rng(seed)
    s = Scene(name=f"bench-{seed}", ground=Plane(0.0, "grass"))
    for _ in range(count):
        x, y = (float(v) for v in rng.uniform(-extent, extent, 2))
        kind = rng.integers(4)
        if kind == 0:
            h = float(rng.uniform(1.0, 4.0))
            s.cylinders.append(Cylinder((x, y, h), float(rng.uniform(0.1, 0.5)), h, "z", "bark"))
        elif kind == 1:
            s.spheres.append(Sphere((x, y, float(rng.uniform(0.5, 5.0))), float(rng.uniform(0.3, 1.5)), "foliage"))
        elif kind == 2:
            half = tuple(float(v) for v in rng.uniform(0.3, 2.0, 3))
            s.boxes.append(Box((x, y, half[2]), half, float(rng.uniform(-np.pi, np.pi)), "concrete"))
        else:
            axis = "x" if rng.random() < 0.5 else "y"
            s.cylinders.append(
                Cylinder((x, y, float(rng.uniform(1, 4))), 0.08, float(rng.uniform(1, 3)), axis, "metal")
            )
    return s


def poses(batch: int, seed: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    rng = np.random.default_rng(seed)
    pos = torch.tensor(rng.uniform([-20, -20, 1.0], [20, 20, 3.0], (batch, 3)), dtype=torch.float32)
    rpy = torch.tensor(rng.uniform(-1, 1, (batch, 3)) * np.array([0.3, 0.3, np.pi]), dtype=torch.float32)
    return pos, rpy_to_matrix(rpy)


def frames_per_s(scene: Scene, rig: Rig, batch: int, *, rgb: bool, backend: str, repeats: int, seconds: float):
    """Best and worst wall-clock frames/s over ``repeats`` runs, and the least CPU time per frame (all threads
    of this process, microseconds): the CPU figure is what the cores' load by other processes changes least."""
    sb = SceneBatch.from_scenes([scene] * batch)
    pos, rot = poses(batch)
    render(sb, rig, pos, rot, MAX_RANGE, rgb=rgb, backend=backend)  # warm-up (and numba compile)
    rates, cpu = [], []
    for _ in range(repeats):
        n, t0, c0 = 0, time.perf_counter(), time.process_time()
        while True:
            render(sb, rig, pos, rot, MAX_RANGE, rgb=rgb, backend=backend)
            n += 1
            dt = time.perf_counter() - t0
            if dt >= seconds:
                break
        rates.append(n * batch / dt)
        cpu.append((time.process_time() - c0) / (n * batch) * 1e6)
    return max(rates), min(rates), min(cpu)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seconds", type=float, default=1.0)
    args = parser.parse_args()
    torch.set_num_threads(2)
    scene = clutter_scene()
    erp = make_rig("erp", 64, 128)
    cases = [
        ("erp_b32", erp, 32, False, "cpu"),
        ("erp_b256", erp, 256, False, "cpu"),
        ("cube32_b256", make_rig("cube", 32), 256, False, "cpu"),
        ("fisheye4_64_b256", make_rig("fisheye4", 64), 256, False, "cpu"),
        ("erp_rgb_b32", erp, 32, True, "cpu"),
        ("erp_torch_b32", erp, 32, False, "torch"),
    ]
    results = {}
    print(f"scene: {scene.num_primitives} primitives, max range {MAX_RANGE} m, torch threads {torch.get_num_threads()}")
    print(f"load average before: {os.getloadavg()[0]:.2f} (2 cores shared with other work)")
    print(f"{'case':<20} {'batch':>6} {'best frames/s':>14} {'worst':>10} {'cpu us/frame':>13}")
    for name, rig, batch, rgb, backend in cases:
        reps = 2 if backend == "torch" else args.repeats
        best, worst, cpu = frames_per_s(scene, rig, batch, rgb=rgb, backend=backend, repeats=reps, seconds=args.seconds)
        results[name] = (best, worst, cpu)
        print(f"{name:<20} {batch:>6} {best:>14.0f} {worst:>10.0f} {cpu:>13.1f}")
    summary = {
        "erp_frames_per_s": round(results["erp_b256"][0]),
        "erp_frames_per_s_b32": round(results["erp_b32"][0]),
        "erp_frames_per_s_b256_worst": round(results["erp_b256"][1]),
        "erp_frames_per_s_b32_worst": round(results["erp_b32"][1]),
        "cube32_frames_per_s": round(results["cube32_b256"][0]),
        "fisheye4_64_frames_per_s": round(results["fisheye4_64_b256"][0]),
        "erp_rgb_frames_per_s": round(results["erp_rgb_b32"][0]),
        "torch_bruteforce_erp_frames_per_s": round(results["erp_torch_b32"][0], 1),
        "speedup_over_bruteforce": round(results["erp_b256"][0] / results["erp_torch_b32"][0], 1),
        "erp_cpu_us_per_frame_b256": round(results["erp_b256"][2], 1),
        "erp_cpu_us_per_frame_b32": round(results["erp_b32"][2], 1),
        "load_average_after": round(os.getloadavg()[0], 2),
        "primitives": scene.num_primitives,
    }
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
