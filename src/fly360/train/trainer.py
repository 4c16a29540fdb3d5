"""The training loop: fresh episodes per iteration, BPTT through the simulator, AdamW + cosine, validation.

Randomness: iteration ``i`` of rank ``r`` draws everything (worlds, episodes, dynamics noise, depth noise)
from generators seeded by ``(seed, r, i)``, so a run resumed from a checkpoint replays exactly the
iterations the uninterrupted run would have made. The validation batch uses fixed seeds of its own
(independent of the run seed), so runs of different seeds and methods are compared on the same episodes.

Data parallel: under ``torch.distributed`` (``torchrun``; gloo on CPU, nccl on GPU) every rank simulates
its own batch and the gradients are averaged with ``all_reduce`` before clipping and the optimiser step;
rank 0 validates, logs and checkpoints.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

from fly360.control import PolicyController, RenderSettings
from fly360.errors import Fly360Error
from fly360.policies import Policy, build
from fly360.runs.checkpoint import check_resumable
from fly360.runs.log import RunLog, plot_run
from fly360.runs.threads import set_threads
from fly360.sim import SimConfig
from fly360.stopping import StopRequest
from fly360.train.checkpoint import (
    has_checkpoint,
    load_checkpoint,
    load_same_network,
    save_checkpoint,
)
from fly360.train.config import TrainConfig
from fly360.train.episodes import GOAL, HOVER, FixedThrows, sample_episodes, to_device
from fly360.train.rollout import RolloutResult, run_rollout

CONFIG_NAME = "config.json"
VALIDATION_SEED = 20_251_213  # the fixed validation batch (world seeds and episode draws)
# Options that may differ when a run is resumed (they change neither the schedule nor the random stream).
RESUMABLE_CHANGES = ("device", "threads", "checkpoint_minutes", "tensorboard", "render_backend", "val_every")


def lr_at(cfg: TrainConfig, iteration: int) -> float:
    """Cosine schedule from ``lr`` to ``lr * lr_final_ratio`` at the last iteration."""
    frac = iteration / max(1, cfg.iterations - 1)
    lo = cfg.lr * cfg.lr_final_ratio
    return lo + (cfg.lr - lo) * 0.5 * (1.0 + math.cos(math.pi * min(frac, 1.0)))


def _seed(*parts: int) -> int:
    return int(np.random.SeedSequence([int(p) for p in parts]).generate_state(1)[0])


def build_policy(cfg: TrainConfig) -> Policy:
    """The network of ``cfg`` (refusing a rig the method does not render)."""
    policy = build(cfg.method, **cfg.policy_overrides)
    if cfg.rig is not None and cfg.rig != policy.spec.rig:
        raise Fly360Error(
            f"method {cfg.method!r} renders the {policy.spec.rig!r} rig, not {cfg.rig!r}: drop the rig option "
            f"or pick a method that uses {cfg.rig!r}"
        )
    return policy


class Trainer:
    """One training run in ``run_dir`` (``config.json``, ``log.csv``, ``checkpoint/``, ``loss.png``)."""

    def __init__(self, cfg: TrainConfig, run_dir: str | Path, *, resume: bool = False) -> None:
        self.cfg, self.run_dir = cfg, Path(run_dir)
        self.rank = dist.get_rank() if dist.is_initialized() else 0
        self.world_size = dist.get_world_size() if dist.is_initialized() else 1
        if cfg.device == "cuda" and not torch.cuda.is_available():
            raise Fly360Error("device 'cuda' asked for but no CUDA GPU is visible: use --device cpu")
        if cfg.threads:
            set_threads(cfg.threads)
        self.device = torch.device(cfg.device, self.rank % max(1, torch.cuda.device_count())) \
            if cfg.device == "cuda" else torch.device("cpu")  # fmt: skip
        self._check_run_dir(resume)
        torch.manual_seed(_seed(cfg.seed, 0, 2**20))  # network init: identical on every rank
        self.policy = build_policy(cfg)
        if cfg.init_from is not None and not resume:  # a resumed run loads its own checkpoint below
            fix = "pick a checkpoint of the same network or change --method / policy_overrides to match it"
            load_same_network(self.policy, cfg.init_from, f"init_from {cfg.init_from}", fix)
        self.policy = self.policy.to(self.device)
        self.policy.train()
        self.optimizer = torch.optim.AdamW(self.policy.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        self.ema = None  # the moving average of the weights (every rank keeps the same one)
        if cfg.ema_decay > 0:
            self.ema = AveragedModel(self.policy, multi_avg_fn=get_ema_multi_avg_fn(cfg.ema_decay))
        self.sim = SimConfig(yaw_mode=cfg.yaw_mode, randomize=cfg.randomize_dynamics, grad_decay=cfg.grad_decay)
        self.controller = PolicyController(
            self.policy,
            RenderSettings(
                max_range=cfg.max_range,
                depth_noise=cfg.depth_noise,
                depth_noise_pooled=cfg.depth_noise_pooled,
                backend=cfg.render_backend,
            ),
        )
        self.controller.checkpoint = cfg.grad_checkpoint
        self.iteration, self.elapsed = 0, 0.0
        self.last_val: dict[str, float] = {}
        self.local_loss = math.nan
        self.stopped_by: str | None = None  # the signal that stopped :meth:`run` before its end
        if resume:
            info = load_checkpoint(self.run_dir, self.policy, self.optimizer, self.ema)
            self.iteration, self.elapsed = int(info["iteration"]), float(info.get("elapsed_s", 0.0))
            self.last_val = info.get("last_val", {})
        self._write_config()
        if self.world_size > 1:
            for p in self.policy.parameters():
                dist.broadcast(p.data, 0)
        self._val_episodes = None

    # ----- run directory -----
    def _check_run_dir(self, resume: bool) -> None:
        path = self.run_dir / CONFIG_NAME
        if resume:
            if not path.is_file() or not has_checkpoint(self.run_dir):
                raise Fly360Error(f"{self.run_dir}: no checkpoint to resume from (start it without --resume)")
            saved = TrainConfig.from_dict(json.loads(path.read_text()))
            check_resumable(saved.to_dict(), self.cfg.to_dict(), RESUMABLE_CHANGES, self.run_dir)
        elif has_checkpoint(self.run_dir):
            raise Fly360Error(f"{self.run_dir} already holds a run: pass --resume to continue it or pick another --out")

    def _write_config(self) -> None:
        """``config.json``, written once the run is known to start: a refused run leaves no folder behind."""
        if self.rank == 0:
            path = self.run_dir / CONFIG_NAME
            self.run_dir.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(f".tmp{self.rank}")
            tmp.write_text(self.cfg.to_json() + "\n")  # on resume: the same options (device etc. may change)
            tmp.replace(path)  # atomic: other ranks may be reading it

    # ----- one iteration -----
    def train_iteration(self) -> dict[str, Any]:
        """Sample a batch, roll it out with gradients, all-reduce, clip, step. Returns the log row."""
        cfg, i = self.cfg, self.iteration
        t0 = time.perf_counter()
        rng = np.random.default_rng(_seed(cfg.seed, self.rank, i))
        episodes = sample_episodes(cfg, rng, [int(s) for s in rng.integers(0, 2**31, cfg.batch_size)])
        episodes = to_device(episodes, self.device)
        gen = torch.Generator(device=self.device).manual_seed(_seed(cfg.seed, self.rank, i, 1))
        self.controller.generator = gen
        lr = self.set_lr()
        self.optimizer.zero_grad(set_to_none=True)
        result = run_rollout(
            self.controller, episodes, self.sim, cfg.rollout_steps, generator=gen, weights=cfg.loss,
            tbptt_window=cfg.tbptt_window,
        )  # fmt: skip
        grad_norm = self.apply_gradients()
        metrics = result.metrics(cfg.drone_radius)
        self.local_loss = result.terms["total"]  # this rank's own batch (before averaging over ranks)
        stats = torch.tensor([result.terms["total"], metrics["success"]], dtype=torch.float64)
        if self.world_size > 1:
            dist.all_reduce(stats)
            stats /= self.world_size
        wall = time.perf_counter() - t0
        self.elapsed += wall
        row = {"iteration": self.iteration, "lr": lr, "wall_s": round(self.elapsed, 3), **result.terms,
               "total": float(stats[0]), "grad_norm": grad_norm, "train_success": float(stats[1]),
               "drone_steps_per_s": round(cfg.batch_size * cfg.rollout_steps * self.world_size / wall, 1)}  # fmt: skip
        return row

    def set_lr(self) -> float:
        """Set (and return) the schedule's learning rate for the current iteration."""
        lr = lr_at(self.cfg, self.iteration)
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        return lr

    def apply_gradients(self) -> float:
        """Average the gradients over the ranks, clip them, step the optimiser (and the weight average) unless
        they are not finite, and count the iteration; returns the gradient norm before clipping."""
        cfg = self.cfg
        params = [p for p in self.policy.parameters() if p.grad is not None]
        if self.world_size > 1:
            for p in params:
                dist.all_reduce(p.grad)
                p.grad /= self.world_size
        grad_norm = float(torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip if cfg.grad_clip > 0 else math.inf))
        if math.isfinite(grad_norm):
            self.optimizer.step()
            if self.ema is not None:
                self.ema.update_parameters(self.policy)
        self.iteration += 1
        return grad_norm

    # ----- validation -----
    def validation_episodes(self):
        """The fixed validation batch: hover with the benchmark's thrown spheres, and goal flights."""
        cfg = self.cfg
        if self._val_episodes is None:
            rng = np.random.default_rng(VALIDATION_SEED)
            n = cfg.val_batch
            n_goal = int(round(cfg.val_goal_share * n))
            kinds = [HOVER] * (n - n_goal) + [GOAL] * n_goal
            seeds = [10**9 + k for k in range(n)]
            launch = FixedThrows(
                cfg.val_launch_count, cfg.val_launch_speed, cfg.val_launch_radius, cfg.val_launch_distance
            )
            ep = sample_episodes(cfg, rng, seeds, kinds=kinds, launch=launch, max_steps=cfg.val_steps)
            self._val_episodes = to_device(ep, self.device)
        return self._val_episodes

    def validate(self) -> dict[str, float]:
        """Success rate (no contact within ``drone_radius``) and mean collision time on the fixed batch."""
        ep = self.validation_episodes()
        gen = torch.Generator(device=self.device).manual_seed(VALIDATION_SEED)
        self.controller.generator = gen
        self.policy.eval()
        try:
            res: RolloutResult = run_rollout(
                self.controller, ep, self.sim, self.cfg.val_steps, generator=gen, weights=self.cfg.loss, grad=False
            )
        finally:
            self.policy.train()
        m = res.metrics(self.cfg.drone_radius, ep.kind.cpu())
        return {
            "val_success": m["success"], "val_success_hover": m.get("success_hover", float("nan")),
            "val_success_goal": m.get("success_goal", float("nan")), "val_collision_time": m["collision_time"],
            "val_min_clearance": m["min_clearance"], "val_loss": res.terms["total"],
        }  # fmt: skip

    # ----- the loop -----
    def save(self) -> None:
        if self.rank == 0:
            info = {"iteration": self.iteration, "elapsed_s": self.elapsed, "last_val": self.last_val,
                    "world_size": self.world_size}  # fmt: skip
            save_checkpoint(self.run_dir, self.policy, self.optimizer, info, self.ema)

    def run(
        self, until: int | None = None, progress: bool = True, stop: StopRequest | None = None
    ) -> list[dict[str, Any]]:
        """Train up to iteration ``until`` (default: the config's last); checkpoint periodically and at the end.

        Once ``stop`` is set (a signal, see :mod:`fly360.stopping`) on any rank, every rank finishes the
        iteration, the checkpoint is written and the loop returns with :attr:`stopped_by` naming the signal."""
        cfg = self.cfg
        end = min(cfg.iterations, until if until is not None else cfg.iterations)
        log = RunLog(self.run_dir, self.iteration, cfg.tensorboard) if self.rank == 0 else None
        bar = None
        if progress and self.rank == 0:
            from tqdm import tqdm

            bar = tqdm(total=cfg.iterations, initial=self.iteration, desc=f"train {cfg.method}", dynamic_ncols=True)
        rows: list[dict[str, Any]] = []
        last_save = time.monotonic()
        try:
            if self.iteration == 0 and cfg.val_every and self.rank == 0:
                self.last_val = self.validate()
                if log is not None:
                    log.write({"iteration": 0, "lr": lr_at(cfg, 0), "wall_s": 0.0, **self.last_val})
            while self.iteration < end:
                row = self.train_iteration()
                if not math.isfinite(row["total"]):
                    raise Fly360Error(
                        f"iteration {self.iteration}: the loss became {row['total']}; lower --set lr=... or "
                        f"grad_clip, or resume from the last checkpoint"
                    )
                if cfg.val_every and self.iteration % cfg.val_every == 0 and self.rank == 0:
                    self.last_val = self.validate()
                    row.update(self.last_val)
                rows.append(row)
                if log is not None:
                    log.write(row)
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix_str(_postfix(row, self.last_val))
                due = time.monotonic() - last_save > 60.0 * cfg.checkpoint_minutes
                asked = bool(stop)
                if self.world_size > 1:  # every rank must agree: rank 0's clock decides, any rank's signal stops
                    flags = torch.tensor([float(due and self.rank == 0), float(asked)])
                    dist.all_reduce(flags, op=dist.ReduceOp.MAX)
                    due, asked = bool(flags[0]), bool(flags[1])
                if due or asked or self.iteration == end:
                    self.save()
                    last_save = time.monotonic()
                if asked and self.iteration < end:
                    self.stopped_by = stop.signal if stop else "another rank's signal"
                    if self.world_size > 1:
                        dist.barrier()  # no rank exits (and has the launcher kill the others) before the save
                    break
        finally:
            if bar is not None:
                bar.close()
            if log is not None:
                log.close()
        if self.rank == 0 and rows:
            plot_run(self.run_dir)
        return rows


def _postfix(row: dict[str, Any], val: dict[str, float]) -> str:
    shown = (("loss", "total"), ("trk", "tracking"), ("avoid", "avoid"), ("coll", "collide"),
             ("acc", "imitation_accel"), ("vel", "imitation_velocity"), ("train-ok", "train_success"))  # fmt: skip
    parts = [f"{name} {row[key]:.3f}" for name, key in shown if key in row]
    if val:
        parts.append(f"val-ok {val['val_success']:.2f} (hover {val['val_success_hover']:.2f})")
    return " ".join(parts)
