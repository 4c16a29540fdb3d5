"""What a run leaves behind for a person: the per-iteration CSV, optional TensorBoard, and ``loss.png``."""

from __future__ import annotations

import csv
import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from fly360.errors import Fly360Error

LOG_NAME = "log.csv"
PLOT_NAME = "loss.png"
TERMS = (
    "total",
    "tracking",
    "avoid",
    "collide",
    "acceleration",
    "jerk",
    "velocity_prediction",
    "imitation_accel",
    "imitation_velocity",
)  # the paper's loss terms, and the distill trainer's
COLUMNS = (
    "iteration", "lr", "wall_s", *TERMS, "grad_norm", "train_success", "drone_steps_per_s",
    "val_success", "val_success_hover", "val_success_goal", "val_collision_time", "val_min_clearance", "val_loss",
    "round", "beta", "dataset_steps", "samples_per_s",
)  # fmt: skip


class RunLog:
    """Appends one CSV row per iteration (rows after ``start`` from an interrupted run are dropped first)."""

    def __init__(
        self, run_dir: Path, start: int, tensorboard: bool = False, columns: tuple[str, ...] = COLUMNS
    ) -> None:
        self.path, self.columns = run_dir / LOG_NAME, columns
        rows = read_log(self.path) if self.path.is_file() else []
        rows = [r for r in rows if int(float(r["iteration"])) <= start]
        with self.path.open("w", newline="") as f:
            w = csv.DictWriter(f, columns)
            w.writeheader()
            w.writerows({k: r.get(k, "") for k in columns} for r in rows)
        self.tb = _tensorboard(run_dir / "tb") if tensorboard else None

    def write(self, row: dict[str, Any]) -> None:
        with self.path.open("a", newline="") as f:
            cells = {k: _fmt(row.get(k, "")) for k in self.columns}
            csv.DictWriter(f, self.columns, extrasaction="ignore").writerow(cells)
        if self.tb is not None:
            for k, v in row.items():
                if k != "iteration" and isinstance(v, int | float) and math.isfinite(v):
                    self.tb.add_scalar(k, v, int(row["iteration"]))

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()


def _fmt(v: Any) -> Any:
    return repr(v) if isinstance(v, float) else v  # repr: exact round trip (resume comparisons)


def _tensorboard(path: Path) -> Any:
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # optional dependency
        warnings.warn("tensorboard is not installed: logging to CSV only (pip install tensorboard)", stacklevel=2)
        return None
    return SummaryWriter(str(path))


def read_log(path: Path) -> list[dict[str, str]]:
    with Path(path).open(newline="") as f:
        return list(csv.DictReader(f))


def run_log(run_dir: str | Path) -> list[dict[str, str]]:
    """The logged iterations of a training run directory (clear error when there are none)."""
    log = Path(run_dir) / LOG_NAME
    if not log.is_file():
        raise Fly360Error(f"{run_dir}: no {LOG_NAME} (not a training run directory?)")
    rows = read_log(log)
    if not rows:
        raise Fly360Error(f"{log}: no iterations logged yet")
    return rows


def column(rows: list[dict[str, str]], name: str) -> tuple[list[float], list[float]]:
    """Iterations and values of one log column, where it was written (validation columns: every val_every)."""
    xs, ys = [], []
    for r in rows:
        if r.get(name) not in (None, ""):
            xs.append(float(r["iteration"]))
            ys.append(float(r[name]))
    return xs, ys


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_run(run_dir: str | Path) -> Path:
    """Write ``loss.png`` (loss terms and validation success against iterations) for a run directory."""
    run_dir = Path(run_dir)
    rows = run_log(run_dir)
    plt = _pyplot()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.2))
    for name in TERMS:
        xs, ys = column(rows, name)
        if xs and any(y > 0 for y in ys):
            ax1.plot(xs, [max(y, 1e-6) for y in ys], lw=2.0 if name == "total" else 1.0, label=name)
    xs, ys = column(rows, "total")
    if len(ys) >= 10:  # the training loss is noisy (fresh worlds every iteration): add a running mean
        k = max(5, len(ys) // 20)
        smooth = np.convolve(ys, np.ones(k) / k, mode="valid")
        ax1.plot(xs[k - 1 :], smooth, color="black", lw=1.5, label=f"total, mean of {k}")
    xs, ys = column(rows, "val_loss")
    if xs:
        ax1.plot(xs, ys, "k--", marker="o", ms=3, lw=1.0, label="validation total")
    ax1.set_yscale("log")
    ax1.set_xlabel("iteration")
    ax1.set_ylabel("weighted loss term")
    if ax1.get_legend_handles_labels()[0]:
        ax1.legend(fontsize=8)
    ax1.grid(alpha=0.3)
    for name, label in (("val_success", "validation (all)"), ("val_success_hover", "validation hover"),
                        ("train_success", "training batch")):  # fmt: skip
        xs, ys = column(rows, name)
        if xs:
            ax2.plot(xs, ys, marker="o" if name != "train_success" else None, ms=3, label=label,
                     alpha=0.5 if name == "train_success" else 1.0)  # fmt: skip
    xs, ys = column(rows, "val_collision_time")
    if xs:
        ax3 = ax2.twinx()
        ax3.plot(xs, ys, "r:", marker="s", ms=3, label="validation collision time (s)")
        ax3.set_ylabel("mean collision time per episode (s)", color="tab:red")
        ax3.set_ylim(bottom=0)
        ax3.legend(fontsize=8, loc="center right")
    ax2.set_ylim(-0.02, 1.02)
    ax2.set_xlabel("iteration")
    ax2.set_ylabel("success rate (no collision)")
    if ax2.get_legend_handles_labels()[0]:
        ax2.legend(fontsize=8)
    ax2.grid(alpha=0.3)
    fig.suptitle(str(run_dir.name))
    fig.tight_layout()
    out = run_dir / PLOT_NAME
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def plot_comparison(run_dirs: list[str | Path], out: str | Path) -> Path:
    """Validation curves of several runs in one picture: hover success and collision time per episode."""
    logs = [(Path(r), run_log(r)) for r in run_dirs]
    plt = _pyplot()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.2))
    for run_dir, rows in logs:
        xs, ys = column(rows, "val_success_hover")
        ax1.plot(xs, ys, marker="o", ms=3, label=run_dir.name)
        xs, ys = column(rows, "val_collision_time")
        ax2.plot(xs, ys, marker="s", ms=3, label=run_dir.name)
    ax1.set_ylim(-0.02, 1.02)
    ax1.set_ylabel("validation success, hover episodes")
    ax2.set_ylim(bottom=0)
    ax2.set_ylabel("validation collision time per episode (s)")
    for ax in (ax1, ax2):
        ax.set_xlabel("iteration")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
