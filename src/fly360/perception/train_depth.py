"""``fly360 train-depth``: train the panodepth network on simulator RGB-D panoramas drawn on the fly.

Loss (metric, scale-aware; never scale-invariant, since the policy needs metres): per pixel the log error
``e = log d_pred - log clamp(d_true, min_depth, max_depth)``; ``L = mean |e| + grad_weight (mean |dx e| +
mean |dy e|)`` with the longitude difference taken circularly. The gradient term sharpens depth edges (the
outlines of thin obstacles) without ever letting the scale float. AdamW, linear warm-up then cosine decay.

Randomness: iteration ``i`` draws its batch from ``numpy.random.default_rng([seed, i])`` alone, so a run
resumed from a checkpoint replays exactly the iterations the uninterrupted run would have made. The
validation batch has fixed seeds of its own (same for every run): AbsRel, RMSE and delta < 1.25 over the
pixels that hit something within the renderer's range.

Run directory: ``config.json`` (the options), ``log.csv``, ``loss.png`` and ``checkpoint/``, which holds the
network as a loadable panodepth checkpoint (``model.safetensors`` + ``config.json``, so
``load_backend(RUN / "checkpoint")`` works) plus ``trainer.safetensors`` / ``trainer.json`` (AdamW state,
iteration, elapsed time). It is written to ``checkpoint.tmp`` and renamed, so a killed run keeps the last
good one. With ``--minutes`` the iteration count is fixed after timing the first iterations, so the cosine
schedule ends on time; it is recorded in ``trainer.json`` and a resumed run keeps it. ``--init DIR`` starts
from a trained checkpoint (fine-tuning with a fresh schedule and data stream).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from torch import Tensor

from fly360.errors import Fly360Error, require_number
from fly360.flags import alias, non_negative_int, positive_float, positive_int
from fly360.perception.depth_data import DataConfig, sample_batch
from fly360.perception.panodepth import (
    CONFIG,
    PanoDepthConfig,
    PanoDepthNet,
    load_backend,
    load_network,
    save_network,
)
from fly360.runs.checkpoint import atomic_directory, check_resumable, optimizer_tensors, restore_optimizer
from fly360.runs.folders import check_output
from fly360.runs.log import LOG_NAME, RunLog, read_log
from fly360.stopping import StopRequest

PRESETS = ("standard", "tiny")
VALIDATION_SEED = 360_2026  # the fixed validation panoramas (``train`` worlds, a seed stream of their own)
TIMING_ITERATIONS = 20  # --minutes: iterations timed before the total is fixed
DEFAULT_ITERATIONS = 3000
RESUMABLE_CHANGES = ("threads", "checkpoint_minutes")
CHECKPOINT_DIR, STATE_TENSORS, STATE_JSON = "checkpoint", "trainer.safetensors", "trainer.json"
COLUMNS = ("iteration", "lr", "wall_s", "loss", "log_l1", "log_grad", "grad_norm", "val_loss", "val_absrel",
           "val_rmse", "val_delta1")  # fmt: skip


@dataclass(frozen=True)
class DepthTrainConfig:
    """One panodepth training run (written to ``config.json``; compared field by field on resume)."""

    preset: str = "standard"
    seed: int = 0
    iterations: int | None = DEFAULT_ITERATIONS  # None: fixed from ``minutes`` after timing
    minutes: float | None = None
    batch_size: int = 16
    lr: float = 2e-3
    lr_final_ratio: float = 0.02
    warmup: int = 50
    weight_decay: float = 1e-4
    grad_clip: float = 1.0
    grad_weight: float = 0.5
    val_batch: int = 64
    val_every: int = 100
    checkpoint_minutes: float = 3.0
    threads: int = 1
    init: str = ""  # a panodepth checkpoint to start from (fine-tuning); "" starts from random weights
    network: dict[str, Any] = field(default_factory=dict)  # PanoDepthConfig options
    data: dict[str, Any] = field(default_factory=dict)  # DataConfig options (its size follows the network)

    def __post_init__(self) -> None:
        if (self.iterations is None) == (self.minutes is None):
            raise Fly360Error("train-depth: give exactly one of --iterations N or --minutes M")
        for name, low in (("batch_size", 1), ("val_batch", 1), ("seed", 0), ("warmup", 0), ("val_every", 0),
                          ("threads", 0), ("iterations", 1)):  # fmt: skip
            value = getattr(self, name)
            if value is None and name == "iterations":
                continue
            require_number(value, f"train-depth: {name}", positive=low == 1, integer=True)
        for name in ("lr", "checkpoint_minutes") + (("minutes",) if self.minutes is not None else ()):
            require_number(getattr(self, name), f"train-depth: {name}", positive=True)
        self.network_config()  # validates
        self.data_config()

    def network_config(self) -> PanoDepthConfig:
        return PanoDepthConfig.from_dict(self.network)

    def data_config(self) -> DataConfig:
        net = self.network_config()
        names = {f.name for f in dataclasses.fields(DataConfig)} - {"height", "width", "max_range"}
        unknown = sorted(set(self.data) - names)
        if unknown:
            raise Fly360Error(f"train-depth: unknown data option(s) {', '.join(unknown)}; options: {sorted(names)}")
        data = {k: tuple(v) if isinstance(v, list) else v for k, v in self.data.items()}
        return DataConfig(height=net.height, width=net.width, max_range=net.max_depth, **data)

    def to_dict(self) -> dict[str, Any]:
        return json.loads(json.dumps(asdict(self)))  # tuples -> lists, as on disk

    def replace(self, **changes: Any) -> DepthTrainConfig:
        return dataclasses.replace(self, **changes)

    @staticmethod
    def from_dict(data: dict[str, Any]) -> DepthTrainConfig:
        names = {f.name for f in dataclasses.fields(DepthTrainConfig)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise Fly360Error(f"train-depth config has unknown field(s) {', '.join(unknown)}")
        return DepthTrainConfig(**data)


def preset(name: str, **changes: Any) -> DepthTrainConfig:
    """``standard``: the shipped network on one CPU core; ``tiny``: a 16x32 network for tests (seconds)."""
    if name not in PRESETS:
        raise Fly360Error(f"train-depth: unknown preset {name!r}; use one of {', '.join(PRESETS)}")
    base: dict[str, Any] = {"preset": name}
    if name == "tiny":
        base.update(
            network={"height": 16, "width": 32, "channels": [8, 12, 16], "init_depth": 6.0}, batch_size=8,
            val_batch=16, val_every=10, iterations=40, lr=3e-3, warmup=5, checkpoint_minutes=60.0,
        )  # fmt: skip
    base.update(changes)
    if base.get("minutes") is not None and "iterations" not in changes:
        base["iterations"] = None
    return DepthTrainConfig(**base)


# ----- loss and metrics -----
def depth_loss(pred: Tensor, target: Tensor, net: PanoDepthConfig, grad_weight: float) -> dict[str, Tensor]:
    """Log-depth L1 plus the L1 of its spatial differences (circular in longitude); see the module docstring."""
    e = torch.log(pred) - torch.log(target.clamp(net.min_depth, net.max_depth))
    l1 = e.abs().mean()
    grad = (e - e.roll(1, -1)).abs().mean() + (e[:, 1:] - e[:, :-1]).abs().mean()
    return {"loss": l1 + grad_weight * grad, "log_l1": l1, "log_grad": grad}


def depth_metrics(pred: Tensor, target: Tensor, max_range: float, min_depth: float = 0.3) -> dict[str, float]:
    """AbsRel, RMSE (m) and delta < 1.25 over pixels whose truth is a hit within ``max_range``."""
    valid = torch.isfinite(target) & (target > 0) & (target < max_range * (1 - 1e-4))
    if not bool(valid.any()):
        raise Fly360Error("depth metrics: no pixel of the truth hits anything within range")
    p, t = pred[valid].double(), target[valid].double().clamp_min(min_depth)
    ratio = torch.maximum(p / t, t / p)
    return {
        "absrel": float(((p - t).abs() / t).mean()),
        "rmse": float(((p - t) ** 2).mean().sqrt()),
        "delta1": float((ratio < 1.25).double().mean()),
    }


# ----- the run -----
def _lr(cfg: DepthTrainConfig, i: int, total: int | None) -> float:
    if i < cfg.warmup:
        return cfg.lr * (i + 1) / cfg.warmup
    if total is None:
        return cfg.lr
    frac = min(1.0, (i - cfg.warmup) / max(1, total - cfg.warmup - 1))
    lo = cfg.lr * cfg.lr_final_ratio
    return lo + (cfg.lr - lo) * 0.5 * (1.0 + math.cos(math.pi * frac))


class DepthTrainer:
    """One ``fly360 train-depth`` run in ``run_dir``."""

    def __init__(self, cfg: DepthTrainConfig, run_dir: str | Path, *, resume: bool = False) -> None:
        from fly360.runs.threads import set_threads

        self.cfg, self.run_dir = cfg, Path(run_dir)
        if cfg.threads:
            set_threads(cfg.threads)
        self.net_cfg, self.data_cfg = cfg.network_config(), cfg.data_config()
        self._check_run_dir(resume)
        torch.manual_seed(int(np.random.SeedSequence([cfg.seed, 7]).generate_state(1)[0]))
        self.net = PanoDepthNet(self.net_cfg)
        if cfg.init and not resume:
            start = load_backend(cfg.init).net  # a checkpoint or a train-depth run directory
            if start.config != self.net_cfg:
                raise Fly360Error(
                    f"train-depth: --init {cfg.init} holds network {start.config}, this run builds {self.net_cfg}"
                )
            self.net.load_state_dict(start.state_dict())
        self.optimizer = torch.optim.AdamW(self.net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        self.iteration, self.elapsed, self.total = 0, 0.0, cfg.iterations
        self.last_val: dict[str, float] = {}
        self.stopped_by: str | None = None  # the signal that stopped :meth:`run` before its end
        self._val: tuple[Tensor, Tensor] | None = None
        if resume:
            self._load()
        self._write_config()

    # ----- run directory and checkpoints -----
    def _check_run_dir(self, resume: bool) -> None:
        path, ck = self.run_dir / CONFIG, self.run_dir / CHECKPOINT_DIR / STATE_JSON
        if resume:
            if not path.is_file() or not ck.is_file():
                raise Fly360Error(f"{self.run_dir}: no checkpoint to resume from (start it without --resume)")
            saved = DepthTrainConfig.from_dict(json.loads(path.read_text()))
            check_resumable(saved.to_dict(), self.cfg.to_dict(), RESUMABLE_CHANGES, self.run_dir)
        elif ck.is_file():
            raise Fly360Error(f"{self.run_dir} already holds a run: pass --resume to continue it or pick another --out")

    def _write_config(self) -> None:
        """``config.json``, once the run is known to start: a refused run leaves no folder behind."""
        self.run_dir.mkdir(parents=True, exist_ok=True)
        (self.run_dir / CONFIG).write_text(json.dumps(self.cfg.to_dict(), indent=2, sort_keys=True) + "\n")

    def save(self) -> Path:
        final = self.run_dir / CHECKPOINT_DIR
        with atomic_directory(final) as tmp:
            save_network(self.net, tmp, iteration=self.iteration, seed=self.cfg.seed, preset=self.cfg.preset,
                         validation=self.last_val, elapsed_s=round(self.elapsed, 1))  # fmt: skip
            sd = self.optimizer.state_dict()
            tensors = optimizer_tensors(sd)
            if tensors:
                save_file(tensors, str(tmp / STATE_TENSORS))
            info = {
                "format": "fly360-panodepth-trainer", "iteration": self.iteration, "total": self.total,
                "elapsed_s": self.elapsed, "last_val": self.last_val, "param_groups": sd["param_groups"],
            }  # fmt: skip
            (tmp / STATE_JSON).write_text(json.dumps(info, indent=2, sort_keys=True) + "\n")
        return final

    def _load(self) -> None:
        ck = self.run_dir / CHECKPOINT_DIR
        try:
            info = json.loads((ck / STATE_JSON).read_text())
        except json.JSONDecodeError as exc:
            raise Fly360Error(f"{ck / STATE_JSON}: invalid JSON ({exc})") from None
        trained = load_network(ck)
        if trained.config != self.net_cfg:
            raise Fly360Error(f"{ck}: the checkpoint's network {trained.config} differs from this run's")
        self.net.load_state_dict(trained.state_dict())
        tensors = load_file(str(ck / STATE_TENSORS)) if (ck / STATE_TENSORS).is_file() else {}
        restore_optimizer(self.optimizer, tensors, info["param_groups"], ck)
        self.iteration, self.elapsed = int(info["iteration"]), float(info["elapsed_s"])
        self.total, self.last_val = info.get("total"), info.get("last_val", {})

    # ----- steps -----
    def batch(self, iteration: int) -> tuple[Tensor, Tensor]:
        """The training batch of ``iteration`` (a pure function of the seed and the iteration)."""
        rng = np.random.default_rng([self.cfg.seed, iteration])
        return sample_batch(self.data_cfg, rng, self.cfg.batch_size)

    def validation_batch(self) -> tuple[Tensor, Tensor]:
        if self._val is None:
            rng = np.random.default_rng(VALIDATION_SEED)
            parts = [sample_batch(self.data_cfg, rng, min(16, self.cfg.val_batch - k))
                     for k in range(0, self.cfg.val_batch, 16)]  # fmt: skip
            self._val = torch.cat([p[0] for p in parts]), torch.cat([p[1] for p in parts])
        return self._val

    @torch.no_grad()
    def validate(self) -> dict[str, float]:
        rgb, depth = self.validation_batch()
        self.net.eval()
        try:
            pred = torch.cat([self.net(rgb[k : k + 16]) for k in range(0, rgb.shape[0], 16)])
        finally:
            self.net.train()
        m = depth_metrics(pred, depth, self.net_cfg.max_depth, self.net_cfg.min_depth)
        loss = depth_loss(pred, depth, self.net_cfg, self.cfg.grad_weight)["loss"]
        return {"val_loss": float(loss), **{f"val_{k}": v for k, v in m.items()}}

    def train_iteration(self) -> dict[str, Any]:
        t0 = time.perf_counter()
        rgb, depth = self.batch(self.iteration)
        lr = _lr(self.cfg, self.iteration, self.total)
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        self.optimizer.zero_grad(set_to_none=True)
        terms = depth_loss(self.net(rgb), depth, self.net_cfg, self.cfg.grad_weight)
        terms["loss"].backward()
        clip = self.cfg.grad_clip if self.cfg.grad_clip > 0 else math.inf
        grad_norm = float(torch.nn.utils.clip_grad_norm_(self.net.parameters(), clip))
        if math.isfinite(grad_norm):
            self.optimizer.step()
        self.iteration += 1
        self.elapsed += time.perf_counter() - t0
        return {"iteration": self.iteration, "lr": lr, "wall_s": round(self.elapsed, 3), "grad_norm": grad_norm,
                **{k: float(v.detach()) for k, v in terms.items()}}  # fmt: skip

    def _fix_total(self, timed_s: float, timed_n: int, val_s: float) -> None:
        """``--minutes``: the total that fits the budget at the measured pace (validation included)."""
        per = timed_s / max(1, timed_n) + val_s / max(1, self.cfg.val_every or 10**9)
        self.total = max(self.iteration, int(60.0 * self.cfg.minutes / per))

    def _finished(self, until: int | None) -> bool:
        end = min(x for x in (self.total, until) if x is not None) if (self.total, until) != (None, None) else None
        return end is not None and self.iteration >= end

    def run(
        self, until: int | None = None, progress: bool = True, stop: StopRequest | None = None
    ) -> list[dict[str, Any]]:
        """Train to the end (or to iteration ``until``, or until ``stop`` is set by a signal); checkpoint
        periodically and at the end."""
        cfg = self.cfg
        log = RunLog(self.run_dir, self.iteration, columns=COLUMNS)
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=self.total, initial=self.iteration, desc="train-depth", dynamic_ncols=True)
        rows: list[dict[str, Any]] = []
        last_save, val_s, timed = time.monotonic(), 0.0, [0.0, 0]
        try:
            if self.iteration == 0 and cfg.val_every:
                t0 = time.perf_counter()
                self.last_val = self.validate()
                val_s = time.perf_counter() - t0
                log.write({"iteration": 0, "lr": _lr(cfg, 0, self.total), "wall_s": 0.0, **self.last_val})
            while not self._finished(until):
                before = self.elapsed
                row = self.train_iteration()
                if not math.isfinite(row["loss"]):
                    raise Fly360Error(f"iteration {self.iteration}: the loss became {row['loss']}; lower --lr")
                if self.total is None:
                    if self.iteration > 3:  # the first iterations pay for numba compilation
                        timed = [timed[0] + self.elapsed - before, timed[1] + 1]
                    if timed[1] >= TIMING_ITERATIONS:
                        self._fix_total(timed[0], timed[1], val_s)
                        if bar is not None:
                            bar.total = self.total
                if cfg.val_every and (self.iteration % cfg.val_every == 0 or self._finished(until)):
                    self.last_val = self.validate()
                    row.update(self.last_val)
                rows.append(row)
                log.write(row)
                if bar is not None:
                    bar.update(1)
                    val = f" val AbsRel {self.last_val['val_absrel']:.3f}" if self.last_val else ""
                    bar.set_postfix_str(f"loss {row['loss']:.3f}{val}")
                if stop or self._finished(until) or time.monotonic() - last_save > 60.0 * cfg.checkpoint_minutes:
                    self.save()
                    last_save = time.monotonic()
                if stop and not self._finished(until):
                    self.stopped_by = stop.signal
                    break
        finally:
            if bar is not None:
                bar.close()
        if rows:
            plot_run(self.run_dir)
        return rows


# ----- plot -----
def plot_run(run_dir: str | Path) -> Path:
    """``loss.png``: training and validation loss (left), validation AbsRel and delta < 1.25 (right)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run_dir = Path(run_dir)
    rows = read_log(run_dir / LOG_NAME)

    def col(name: str) -> tuple[np.ndarray, np.ndarray]:
        pts = [(float(r["iteration"]), float(r[name])) for r in rows if r.get(name) not in (None, "")]
        return (np.array([p[0] for p in pts]), np.array([p[1] for p in pts])) if pts else (np.zeros(0), np.zeros(0))

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    x, y = col("loss")
    ax1.plot(x, y, lw=0.6, alpha=0.5, label="training batch")
    if len(y) >= 20:
        k = max(5, len(y) // 25)
        ax1.plot(x[k - 1 :], np.convolve(y, np.ones(k) / k, mode="valid"), "k", lw=1.2, label=f"mean of {k}")
    x, y = col("val_loss")
    ax1.plot(x, y, "r--o", ms=3, lw=1.0, label="validation")
    ax1.set(xlabel="iteration", ylabel="log-depth L1 + gradient term", yscale="log")
    ax1.legend(fontsize=8)
    ax1.grid(alpha=0.3)
    x, y = col("val_absrel")
    ax2.plot(x, y, "-o", ms=3, color="tab:blue", label="validation AbsRel")
    ax2.set(xlabel="iteration", ylabel="AbsRel")
    ax2.grid(alpha=0.3)
    ax3 = ax2.twinx()
    x, y = col("val_delta1")
    ax3.plot(x, y, "-s", ms=3, color="tab:green", label="validation delta < 1.25")
    ax3.set(ylabel="delta < 1.25", ylim=(0, 1))
    handles = ax2.get_legend_handles_labels()[0] + ax3.get_legend_handles_labels()[0]
    ax2.legend(handles, [h.get_label() for h in handles], loc="center right", fontsize=8)
    fig.suptitle(f"panodepth: {run_dir.name}")
    fig.tight_layout()
    out = run_dir / "loss.png"
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


# ----- CLI -----
def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train-depth", help="train the panodepth network on simulator RGB-D panoramas")
    p.add_argument("--out", required=True, help="run directory (config.json, log.csv, loss.png, checkpoint/)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    budget = p.add_mutually_exclusive_group()
    budget.add_argument("--minutes", type=positive_float, default=None,
                        help="wall-clock budget (sets the iteration count)")  # fmt: skip
    budget.add_argument("--iterations", type=positive_int, default=None,
                        help=f"gradient steps (default {DEFAULT_ITERATIONS})")  # fmt: skip
    p.add_argument("--seed", type=non_negative_int, default=None, help="run seed (default 0)")
    p.add_argument("--preset", choices=PRESETS, default=None, help="standard (default) or tiny (tests)")
    p.add_argument("--batch-size", type=positive_int, default=None, help="panoramas per step")
    p.add_argument("--lr", type=positive_float, default=None, help="AdamW learning rate")
    init = p.add_argument("--init-from", dest="init", default=None, metavar="CHECKPOINT",
                          help="start from this panodepth checkpoint's weights (fine-tuning)")  # fmt: skip
    alias(p, "--init", init)
    p.add_argument("--threads", type=positive_int, default=None, help="torch/numba threads (default 1)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd)


def config_from_args(args: argparse.Namespace) -> DepthTrainConfig:
    given = {k: getattr(args, k) for k in ("seed", "batch_size", "lr", "threads", "iterations", "minutes", "init")
             if getattr(args, k) is not None}  # fmt: skip
    if "minutes" in given:
        given["iterations"] = None
    if "iterations" in given and given["iterations"] is not None:
        given["minutes"] = None
    cfg_path = Path(args.out) / CONFIG
    if args.resume and cfg_path.is_file():
        saved = DepthTrainConfig.from_dict(json.loads(cfg_path.read_text()))
        if args.preset not in (None, saved.preset):
            raise Fly360Error(f"cannot resume {args.out} (preset {saved.preset!r}) with --preset {args.preset}")
        return saved.replace(**given)
    return preset(args.preset or "standard", **given)


def _cmd(args: argparse.Namespace) -> int:
    check_output(args.out, folder=True, force=True)  # the trainer refuses a finished run without --resume
    cfg = config_from_args(args)
    with StopRequest("finishing this iteration, then writing a checkpoint") as stop:
        trainer = DepthTrainer(cfg, args.out, resume=args.resume)
        trainer.run(progress=not args.no_progress, stop=stop)
    v = trainer.last_val
    summary = f", validation AbsRel {v['val_absrel']:.3f}, delta<1.25 {v['val_delta1']:.3f}" if v else ""
    print(f"wrote {Path(args.out) / CHECKPOINT_DIR} (iteration {trainer.iteration}{summary})")
    if trainer.stopped_by:
        print(f"stopped by {trainer.stopped_by}: add --resume to the same command to go on")
    return stop.exit_code if trainer.stopped_by else 0
