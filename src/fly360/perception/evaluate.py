"""Depth accuracy and latency of a backend on RGB-D panoramas rendered in the evaluation worlds.

Worlds are the benchmark's (``generate(env, seed + i)``, the seeds :class:`fly360.tasks.TaskBatch` uses for trial
``i``); poses are random free points of each world's flight band (its spawn points first, then uniform free
points, at least ``CLEARANCE`` from everything) with a random heading. Metrics count pixels whose true distance
is below the renderer's max range (something was hit), pooled over all pixels of a world and over all worlds:
AbsRel ``mean |e - t| / t``, RMSE ``sqrt(mean (e - t)^2)`` in metres, and delta<1.25 ``share of max(e/t, t/e) <
1.25``. Latency is the wall time of one ``estimate`` call on a single panorama with torch on one thread.
"""

from __future__ import annotations

import math
import statistics
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from fly360.cameras import erp_rig
from fly360.errors import Fly360Error, require_number
from fly360.geometry import rpy_deg_matrix
from fly360.perception.base import DepthBackend, Panorama
from fly360.render import render
from fly360.runs import folders as outputs
from fly360.scene.generators import generate
from fly360.scene.primitives import Scene, SceneBatch
from fly360.tasks.placement import FreeSpace

CLEARANCE = 0.5  # m from every obstacle for an evaluation pose
METRICS = ("abs_rel", "rmse", "delta1")


@dataclass
class MetricSums:
    """Running sums so per-world and overall metrics pool pixels exactly (not a mean of means)."""

    pixels: int = 0
    abs_rel: float = 0.0
    sq_err: float = 0.0
    delta1: int = 0

    def add(self, estimate: Tensor, truth: Tensor, max_range: float) -> None:
        if estimate.shape != truth.shape:
            raise Fly360Error(f"depth estimate {tuple(estimate.shape)} does not match the truth {tuple(truth.shape)}")
        if not bool(torch.isfinite(estimate).all()):
            raise Fly360Error("the depth backend returned non-finite values (NaN/inf)")
        mask = (truth > 0) & (truth < max_range)
        e, t = estimate[mask].double(), truth[mask].double()
        ratio = torch.maximum(e / t, t / e.clamp_min(1e-9))
        self.pixels += int(mask.sum())
        self.abs_rel += float(((e - t).abs() / t).sum())
        self.sq_err += float(((e - t) ** 2).sum())
        self.delta1 += int((ratio < 1.25).sum())

    def merge(self, other: MetricSums) -> None:
        self.pixels += other.pixels
        self.abs_rel += other.abs_rel
        self.sq_err += other.sq_err
        self.delta1 += other.delta1

    def result(self) -> dict[str, float]:
        n = max(self.pixels, 1)
        return {"abs_rel": self.abs_rel / n, "rmse": math.sqrt(self.sq_err / n), "delta1": self.delta1 / n,
                "pixels": self.pixels}  # fmt: skip


def depth_metrics(estimate: Tensor, truth: Tensor, max_range: float) -> dict[str, float]:
    """AbsRel, RMSE (m), delta<1.25 over the pixels with ``0 < truth < max_range``."""
    sums = MetricSums()
    sums.add(estimate, truth, max_range)
    return sums.result()


def eval_poses(world: Scene, views: int, rng: np.random.Generator) -> tuple[Tensor, Tensor]:
    """``views`` random free positions ``(N, 3)`` and heading-only body rotations ``(N, 3, 3)`` in ``world``."""
    points = FreeSpace(world).free_points(rng, views, CLEARANCE, "depth-evaluation poses")
    yaws = rng.uniform(-180.0, 180.0, size=views)
    rot = np.stack([rpy_deg_matrix(0.0, 0.0, float(y)) for y in yaws])
    return torch.tensor(points, dtype=torch.float32), torch.tensor(rot, dtype=torch.float32)


def render_panoramas(world: Scene, views: int, rng: np.random.Generator, height: int,
                     max_range: float) -> Panorama:  # fmt: skip
    """RGB-D ERP panoramas (``height x 2 height``) of ``world`` at ``views`` random poses, as one batch."""
    pos, rot = eval_poses(world, views, rng)
    shot = render(SceneBatch.from_scenes([world] * views), erp_rig(height, 2 * height), pos, rot, max_range,
                  rgb=True)  # fmt: skip
    return Panorama(shot.rgb[:, 0].permute(0, 3, 1, 2).contiguous(), shot.depth[:, 0])


def latency_ms(backend: DepthBackend, panorama: Panorama, repeats: int = 1) -> list[float]:
    """Wall time (ms) of ``estimate`` on each single panorama of the batch, torch on one thread."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        times = []
        for i in range(panorama.batch_size):
            one = Panorama(panorama.rgb[i : i + 1], None if panorama.depth is None else panorama.depth[i : i + 1])
            for _ in range(repeats):
                start = time.perf_counter()
                backend.estimate(one)
                times.append((time.perf_counter() - start) * 1e3)
        return times
    finally:
        torch.set_num_threads(before)


def evaluate(backend: DepthBackend, *, env: str = "park", worlds: int = 4, views: int = 8, seed: int = 0,
             height: int = 128, max_range: float = 30.0, example: Path | None = None) -> dict:  # fmt: skip
    """Accuracy per world and overall, and batch-1 latency, of ``backend`` (see the module docstring)."""
    for label, value in (("worlds", worlds), ("views", views), ("height", height)):
        require_number(value, f"depth-eval: {label}", positive=True, integer=True)
    total, rows, times = MetricSums(), [], []
    with torch.no_grad():
        for i in range(worlds):
            world = generate(env, seed + i)
            rng = np.random.default_rng([seed + i, 6])  # poses: one stream per world, apart from task layouts
            pano = render_panoramas(world, views, rng, height, max_range)
            if i == 0:
                latency_ms(backend, Panorama(pano.rgb[:1], pano.depth[:1]))  # warm-up (first-call set-up)
            est = torch.cat([backend.estimate(Panorama(pano.rgb[j : j + 1], pano.depth[j : j + 1]))
                             for j in range(views)])  # fmt: skip
            sums = MetricSums()
            sums.add(est, pano.depth, max_range)
            total.merge(sums)
            rows.append({"world": world.name, "world_seed": seed + i, **sums.result()})
            times += latency_ms(backend, pano)
            if example is not None and i == 0:
                write_example(pano, est, max_range, example)
    return {
        "backend": getattr(backend, "name", type(backend).__name__),
        "env": env, "worlds": worlds, "views": views, "seed": seed, "height": height, "width": 2 * height,
        "max_range": max_range, "per_world": rows, "overall": total.result(),
        "latency_ms": {"mean": statistics.fmean(times), "median": statistics.median(times),
                       "p90": float(np.percentile(times, 90)), "samples": len(times), "threads": 1},
    }  # fmt: skip


def write_example(pano: Panorama, estimate: Tensor, max_range: float, path: Path) -> Path:
    """One panorama as rgb | truth | estimate | |error| (fixed colour scales in metres, never per frame)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rgb = pano.rgb[0].permute(1, 2, 0).clamp(0, 1).numpy()
    truth, est = pano.depth[0].numpy(), estimate[0].detach().cpu().numpy()
    fig, axes = plt.subplots(4, 1, figsize=(7, 14))
    axes[0].imshow(rgb)
    axes[0].set_title("RGB panorama")
    for ax, img, title in ((axes[1], truth, "truth (m)"), (axes[2], est, "estimate (m)")):
        im = ax.imshow(img, cmap="turbo_r", vmin=0.0, vmax=max_range)
        ax.set_title(title)
        fig.colorbar(im, ax=ax, fraction=0.025)
    im = axes[3].imshow(np.abs(est - truth), cmap="magma", vmin=0.0, vmax=5.0)
    axes[3].set_title("|estimate - truth| (m)")
    fig.colorbar(im, ax=axes[3], fraction=0.025)
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def markdown_table(doc: dict) -> str:
    """The report's per-world and overall table."""
    head = (f"Depth backend `{doc['backend']}` on `{doc['env']}` ({doc['worlds']} worlds x {doc['views']} views, "
            f"{doc['height']}x{doc['width']} ERP, seed {doc['seed']}; pixels with truth < {doc['max_range']:g} m)\n\n"
            "| world | AbsRel | RMSE (m) | delta<1.25 | pixels |\n|---|---|---|---|---|\n")  # fmt: skip
    lines = [f"| {r['world']} | {r['abs_rel']:.3f} | {r['rmse']:.2f} | {r['delta1']:.3f} | {r['pixels']} |"
             for r in [*doc["per_world"], {**doc["overall"], "world": "**all**"}]]  # fmt: skip
    lat = doc["latency_ms"]
    tail = f"\n\nLatency: {lat['median']:.2f} ms median, {lat['mean']:.2f} ms mean per panorama (batch 1, 1 thread)\n"
    return head + "\n".join(lines) + tail


def write_report(doc: dict, out: str | Path) -> Path:
    """``OUT/depth_eval.json`` and ``OUT/depth_eval.md``; returns the JSON path."""
    return outputs.write_report(out, "depth_eval", markdown_table(doc), doc)
