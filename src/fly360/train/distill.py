"""Teacher-student training (``--preset distill``): the privileged ``oracle`` taught to a sensor policy on the
states the student itself visits (DAgger), with no backward pass through the simulator.

A run has ``distill_rounds`` rounds. Each round first **collects** ``distill_episodes`` training episodes of
``distill_steps`` control steps (the training worlds with thrown spheres, as the ``bptt`` trainer draws them),
flown by a mixture: at every step and in every episode the teacher's command with probability beta (from
``distill_beta`` in round 0 down to 0 in the last round), else the student's own. The student acts with its
own rig, input and yaw strategy; the oracle labels every visited step with the targets of the student's two
outputs (:func:`fly360.control.acceleration_command`): the heading-frame acceleration command
``a = k (u - v_hat)`` and the true heading-frame velocity ``v_hat``. The step is added to an aggregated dataset
of sequences (the network's encoded input at its pooled resolution, the observation, the labels), kept under
``distill_max_steps`` by dropping the oldest rounds. The round then **trains** the recurrent network on random
windows of those sequences (truncated back-propagation through time over ``distill_window`` steps, the first
``distill_burn_in`` of a window that starts inside an episode only warming up the state): Huber losses on the
acceleration and on the velocity estimate, fresh depth noise on every sample, ``iterations / distill_rounds``
AdamW steps per round. Validation (the student alone, the trainer's fixed batch) runs as in the ``bptt``
trainer.

Everything is seeded from ``(seed, round)`` and ``(seed, iteration)``; each round's data is written to
``RUN/distill/round_NN.safetensors`` when it is collected, so a killed run resumes from its last checkpoint
and ends with the same weights as an uninterrupted one.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from safetensors.torch import load_file, save_file
from torch import Tensor

from fly360.control import OracleController
from fly360.errors import Fly360Error
from fly360.policies import encode_depth
from fly360.policies.base import block_max
from fly360.sim import reset, resolve_collisions, sample_dt, step
from fly360.sim.views import Situation
from fly360.train.episodes import sample_episodes
from fly360.train.rollout import yaw_command
from fly360.train.trainer import Trainer, _seed

DATA_DIR = "distill"
FIELDS = ("x", "obs", "accel", "velocity")  # per step: pooled encoded input, observation, the teacher's labels


class Distiller(Trainer):
    """The ``distill`` trainer: :class:`Trainer`'s run directory, checkpoints, validation, log and progress
    bar, with :meth:`train_iteration` replaced by DAgger rounds of collection and imitation."""

    def __init__(self, cfg, out: str | Path, *, resume: bool = False) -> None:
        super().__init__(cfg, out, resume=resume)
        if self.world_size > 1 or self.device.type != "cpu":
            raise Fly360Error("the distill trainer runs in one CPU process: start it without torchrun, --device cpu")
        if self.policy.spec.modality != "depth":
            raise Fly360Error(f"method {cfg.method!r} takes {self.policy.spec.modality} input; distill needs depth")
        self.teacher = OracleController(drone_radius=cfg.drone_radius, k=self.sim.k)
        self.pool = int(self.policy.input_pool)
        self.data: dict[int, dict[str, Tensor]] = {}  # round -> its (episodes, steps, ...) tensors, oldest first
        for r in range(self.round_of(self.iteration) + 1 if resume else 0):
            path = self.data_path(r)
            if path.is_file():
                self._add(r, {k: v for k, v in load_file(str(path)).items()})

    # ----- schedule -----
    @property
    def steps_per_round(self) -> int:
        return max(1, math.ceil(self.cfg.iterations / self.cfg.distill_rounds))

    def round_of(self, iteration: int) -> int:
        return min(self.cfg.distill_rounds - 1, iteration // self.steps_per_round)

    def beta(self, round_: int) -> float:
        """The teacher's share of the commands in round ``round_``: ``distill_beta`` falling linearly to 0."""
        last = self.cfg.distill_rounds - 1
        return float(self.cfg.distill_beta) * (1.0 - round_ / last) if last > 0 else float(self.cfg.distill_beta)

    def data_path(self, round_: int) -> Path:
        return self.run_dir / DATA_DIR / f"round_{round_:02d}.safetensors"

    @property
    def rounds_loaded(self) -> list[int]:
        return list(self.data)

    @property
    def dataset_steps(self) -> int:
        return sum(int(d["obs"].shape[0] * d["obs"].shape[1]) for d in self.data.values())

    # ----- collection -----
    @torch.no_grad()
    def collect(self, round_: int, episodes: int | None = None, beta: float | None = None) -> dict[str, Tensor]:
        """Fly ``episodes`` training episodes with the teacher/student mixture of ``round_`` and label every step.

        Returns ``(episodes, steps, ...)`` tensors: ``x`` the student's encoded input at its pooled resolution
        (float16, without noise), ``obs`` its observation, ``accel`` and ``velocity`` the teacher's heading-frame
        acceleration command and the true heading-frame velocity."""
        cfg = self.cfg
        n = int(episodes or cfg.distill_episodes)
        beta = self.beta(round_) if beta is None else float(beta)
        rng = np.random.default_rng(_seed(cfg.seed, 7, round_))
        ep = sample_episodes(cfg, rng, [int(s) for s in rng.integers(0, 2**31, n)], max_steps=cfg.distill_steps)
        gen = torch.Generator().manual_seed(_seed(cfg.seed, 8, round_))
        noise = torch.Generator().manual_seed(_seed(cfg.seed, 9, round_))
        state = reset(ep.start, self.sim, yaw=ep.yaw, generator=gen)
        scenes, launcher = ep.launcher.update(ep.scenes, state.t, state.p, state.v)
        goal, hidden = ep.goal, self.policy.initial_state(n, torch.device("cpu"), torch.float32)
        self.policy.eval()
        rec: dict[str, list[Tensor]] = {k: [] for k in FIELDS}
        try:
            for _ in range(cfg.distill_steps):
                sit = Situation(state, scenes, goal, ep.max_speed, ep.margin)
                u_t, v_t = self.teacher.act(sit)
                depth = self.controller.perceive(sit)
                clean = encode_depth(depth)
                obs = sit.observation()
                x = encode_depth(depth, cfg.depth_noise, noise, self.pool)
                out, hidden = self.policy(x, obs, hidden)
                teach = torch.rand(n, generator=gen) < beta
                u = torch.where(teach[:, None], u_t, out[:, :3])
                v_hat = torch.where(teach[:, None], v_t, out[:, 3:])
                rec["x"].append((block_max(clean, self.pool) if self.pool > 1 else clean).half())
                rec["obs"].append(obs)
                rec["accel"].append(self.sim.k * (u_t - v_t))
                rec["velocity"].append(v_t)
                yaw_cmd = yaw_command(state, goal) if self.sim.yaw_mode == "track" else None
                dt = sample_dt(n, self.sim, generator=gen)
                state = step(state, u, v_hat, yaw_cmd, dt, self.sim, generator=gen)
                scenes = scenes.moved(dt)
                state = resolve_collisions(state, scenes, cfg.drone_radius, iterations=1)
                goal = goal + ep.goal_velocity * dt[:, None]
                scenes, launcher = launcher.update(scenes, state.t, state.p, state.v)
        finally:
            self.policy.train()
        return {k: torch.stack(v, 1).contiguous() for k, v in rec.items()}  # (episodes, steps, ...)

    def _add(self, round_: int, data: dict[str, Tensor]) -> None:
        """Aggregate a round's data, dropping the oldest rounds beyond ``distill_max_steps``."""
        self.data[round_] = data
        while len(self.data) > 1 and self.dataset_steps > self.cfg.distill_max_steps:
            del self.data[next(iter(self.data))]

    def ensure_round(self, round_: int) -> None:
        """Collect (and write) round ``round_``'s data unless the dataset holds it."""
        if round_ in self.data:
            return
        data = self.collect(round_)
        final = self.data_path(round_)
        final.parent.mkdir(parents=True, exist_ok=True)
        tmp = final.with_suffix(".tmp")
        save_file(data, str(tmp))
        tmp.replace(final)  # a killed run never leaves half a round behind
        self._add(round_, data)

    # ----- imitation -----
    def imitation_loss(self, batch: dict[str, Tensor], burn_in: int, generator: torch.Generator | None
                       ) -> dict[str, Tensor]:  # fmt: skip
        """Huber losses of the student on ``(B, W, ...)`` windows (steps before ``burn_in`` only warm it up)."""
        cfg = self.cfg
        b, w = batch["obs"].shape[:2]
        hidden = self.policy.initial_state(b, torch.device("cpu"), torch.float32)
        preds = []
        for t in range(w):
            x = batch["x"][:, t].float()
            if cfg.depth_noise > 0:
                x = x + cfg.depth_noise * torch.randn(x.shape, generator=generator)
            if self.pool > 1:
                x = x.repeat_interleave(self.pool, -2).repeat_interleave(self.pool, -1)
            out, hidden = self.policy(x, batch["obs"][:, t], hidden)
            preds.append(out)
        out = torch.stack(preds, 1)[:, burn_in:]
        accel = self.sim.k * (out[..., :3] - out[..., 3:])
        terms = {
            "imitation_accel": F.huber_loss(accel, batch["accel"][:, burn_in:]),
            "imitation_velocity": F.huber_loss(out[..., 3:], batch["velocity"][:, burn_in:]),
        }
        terms["total"] = cfg.distill_accel_weight * terms["imitation_accel"] + (
            cfg.distill_velocity_weight * terms["imitation_velocity"]
        )
        return terms

    def sample_windows(self, rng: np.random.Generator) -> tuple[dict[str, Tensor], int]:
        """``batch_size`` windows of ``distill_window`` steps from the aggregate, and the burn-in to skip."""
        cfg = self.cfg
        rounds = list(self.data.values())
        sizes = np.array([d["obs"].shape[0] for d in rounds])
        steps = rounds[0]["obs"].shape[1]
        w = min(cfg.distill_window, steps)
        pick = rng.choice(len(sizes), size=cfg.batch_size, p=sizes / sizes.sum())
        starts = rng.integers(0, steps - w + 1, size=cfg.batch_size)
        burn = 0 if cfg.distill_burn_in <= 0 else min(cfg.distill_burn_in, w - 1)
        # windows that start at an episode's start need no warm-up, but one burn-in serves the batch
        burn = burn if bool((starts > 0).any()) else 0
        rows = [int(rng.integers(0, sizes[k])) for k in pick]
        batch = {f: torch.stack([rounds[k][f][r, s : s + w] for k, r, s in zip(pick, rows, starts, strict=True)])
                 for f in FIELDS}  # fmt: skip
        return batch, burn

    def train_iteration(self) -> dict[str, Any]:
        """One imitation step (collecting the round's data first when a round begins). Returns the log row."""
        cfg, i = self.cfg, self.iteration
        t0 = time.perf_counter()
        round_ = self.round_of(i)
        self.ensure_round(round_)
        rng = np.random.default_rng(_seed(cfg.seed, 10, i))
        batch, burn = self.sample_windows(rng)
        lr = self.set_lr()
        self.optimizer.zero_grad(set_to_none=True)
        terms = self.imitation_loss(batch, burn, torch.Generator().manual_seed(_seed(cfg.seed, 11, i)))
        terms["total"].backward()
        grad_norm = self.apply_gradients()
        wall = time.perf_counter() - t0
        self.elapsed += wall
        w = batch["obs"].shape[1] - burn
        return {"iteration": self.iteration, "lr": lr, "wall_s": round(self.elapsed, 3),
                **{k: float(v.detach()) for k, v in terms.items()}, "grad_norm": grad_norm, "round": round_,
                "beta": round(self.beta(round_), 4), "dataset_steps": self.dataset_steps,
                "samples_per_s": round(cfg.batch_size * w / wall, 1)}  # fmt: skip
