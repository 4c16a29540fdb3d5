"""One benchmark run: a method on one setting, all trials as one batch; ``results.json`` + ``episodes.npz``.

A run directory holds ``results.json`` (settings, seeds, summary with ``sr`` and ``ct``, every episode and
its layout), ``episodes.npz`` (the time-major recordings: positions, goals, obstacles, collisions, for
replays and plots) and ``scenes/trial_XX.json`` (each trial's static world, so a replay needs nothing else).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from fly360.bench.methods import REFERENCES, make_controller
from fly360.bench.metrics import episode_metrics, summarize
from fly360.control import Controller
from fly360.errors import Fly360Error, require_number
from fly360.runs.checkpoint import atomic_directory
from fly360.runs.folders import output_dir
from fly360.runs.provenance import provenance
from fly360.scene.io import save_scene
from fly360.sim import up_vector
from fly360.stopping import StopRequest
from fly360.tasks import TaskBatch, TaskSpec
from fly360.tasks.follow import OFFSET as FOLLOW_OFFSET

FORMAT = "fly360-bench-run"
# The fast path's convolutions in the benchmark: fp32 on every CPU. Left to the host, they run in bf16 where
# the CPU has AVX512-BF16, and closed-loop trials are chaotic, so the same seed then gives other trials on
# such a machine (the shipped fly360 on hover seeds 0-7: 39/80 in fp32, 28/80 in bf16; docs/benchmark.md).
BENCH_CONV_DTYPE = "float32"
RECORDED = ("p", "v", "a", "yaw", "goal", "subject", "dt", "hit", "clearance", "obstacles")


class Interrupted(Fly360Error):
    """A run stopped (SIGINT, SIGTERM) before it flew anything worth keeping."""


@dataclass(frozen=True)
class Setting:
    """A method on one task setting."""

    spec: TaskSpec
    method: str = "no-avoid"
    checkpoint: str | None = None
    trials: int = 10
    seed: int = 0
    depth_noise: float = 0.0  # gamma of the robustness study
    fast_policy: bool = True  # run a policy through optimize_for_inference (see fly360.bench.methods)
    # full perception chain (fly360.bench.methods.PerceptionController): RGB ERP -> depth backend -> policy
    depth: str | None = None  # None: the policy sees rendered depth; else oracle | panodepth | unik3d
    depth_checkpoint: str | None = None  # panodepth / unik3d weights
    depth_height: int | None = None  # ERP height the backend runs at (default: its own size, else the policy's)
    oracle_noise: str = "gaussian"  # --depth oracle: noise model (gamma = depth_noise for "gaussian")

    def label(self) -> str:
        s = self.spec.resolved()
        parts = [s.task, s.env, f"k{s.objects}", f"s{s.speed:g}"]
        if s.radius != 0.3:
            parts.append(f"r{s.radius:g}")
        if s.offset is not None and tuple(s.offset) != FOLLOW_OFFSET:
            parts.append(f"o{s.offset[0]:g}_{s.offset[1]:g}")
        if self.depth_noise:
            parts.append(f"g{self.depth_noise:g}")
        if self.depth is not None:
            realistic = self.depth == "oracle" and self.oracle_noise == "realistic"
            parts.append(f"d{self.depth}" + ("-realistic" if realistic else ""))
        return "-".join(parts)

    def describe(self) -> str:
        s = self.spec.resolved()
        what = "target" if s.task == "follow" else "obstacles"
        noise = f" gamma={self.depth_noise:g}" if self.depth_noise else ""
        if s.offset is not None:
            noise = f" offset={s.offset[0]:g},{s.offset[1]:g} m" + noise
        chain = f" depth={self.depth}" if self.depth is not None else ""
        if self.depth == "oracle" and self.oracle_noise == "realistic":
            chain += "-realistic"
        return f"{self.method} {s.task} {s.env} K={s.objects} {what} {s.speed:g} m/s r={s.radius:g}{noise}{chain}"


@dataclass
class Run:
    setting: Setting
    summary: dict
    episodes: list[dict]
    record: dict[str, np.ndarray]
    batch: TaskBatch
    wall_s: float
    meta: dict = field(default_factory=dict)

    def line(self) -> str:
        s = self.summary
        return (
            f"{self.setting.describe()}: SR {s['successes']}/{s['trials']} "
            f"(95% {100 * s['sr_low']:.0f}-{100 * s['sr_high']:.0f}%)  CT {s['ct']:.2f} s  "
            f"track {s['tracking_error']:.2f} m  min clear {s['min_clearance_worst']:.2f} m  "
            f"speed {s['mean_speed']:.2f} m/s{self.throws_note()}  ({self.setting.trials} trials, "
            f"seed {self.setting.seed}, {self.wall_s:.1f} s{self.incomplete_note()})"
        )

    def throws_note(self) -> str:
        s = self.summary
        return f"  throws hit {s['throws_hit']}/{s['throws']}" if s.get("throws") else ""

    def incomplete_note(self) -> str:
        s = self.summary
        return "" if s.get("complete", True) else f"; incomplete: {s['steps_flown']} of {s['steps']} steps"


@contextmanager
def single_thread():
    """Per-step tensors are tiny: waking torch's worker threads costs more than it saves (and some reductions
    hit a multi-millisecond wake-up on a busy 2-core machine), so benchmark loops run torch on one thread."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def with_duration(setting: Setting, duration: float | None) -> Setting:
    """``setting`` with its spec resolved and, unless ``duration`` is ``None``, that episode length."""
    spec = setting.spec if duration is None else TaskSpec(**{**asdict(setting.spec), "duration": duration})
    return replace(setting, spec=spec.resolved())


def run(setting: Setting, controller: Controller | None = None, *, duration: float | None = None,
        progress: bool = False, stop: StopRequest | None = None,
        started: Callable[[Setting], None] | None = None) -> Run:  # fmt: skip
    """Run every trial of ``setting`` as one batch and compute the metrics (``duration`` overrides the spec's).

    ``progress``: a progress bar of trial-steps on stderr (off where stderr is not a terminal). ``stop``: when
    it is set (SIGINT, SIGTERM) the current control step ends the run; the result then covers the steps flown
    and its summary says ``complete: false``. ``started`` is called once the trials are built, before the first
    step (the CLI says what it flies)."""
    setting = with_duration(setting, duration)
    require_number(setting.trials, "trials", positive=True, integer=True)
    if controller is None:
        controller = make_controller(setting.method, setting.checkpoint, depth_noise=setting.depth_noise,
                                     seed=setting.seed, fast=setting.fast_policy,
                                     conv_dtype=BENCH_CONV_DTYPE, depth=setting.depth,
                                     depth_checkpoint=setting.depth_checkpoint, depth_height=setting.depth_height,
                                     oracle_noise=setting.oracle_noise)  # fmt: skip
    start = time.perf_counter()
    with torch.no_grad(), single_thread():
        batch = TaskBatch(setting.spec, setting.trials, setting.seed)
        controller.reset(batch.trials)
        situation = batch.situation()
        steps: dict[str, list] = {k: [] for k in (*RECORDED, "up")}
        if started is not None:
            started(setting)
        bar = tqdm(total=batch.steps * batch.trials, unit=" trial-steps", unit_scale=True, leave=False,
                   desc=setting.label(), disable=None if progress else True, dynamic_ncols=True)  # fmt: skip
        with bar:
            while not batch.done and not stop:
                u, v_hat = controller.act(situation)
                rec = batch.advance(u, v_hat)
                for key in RECORDED:
                    steps[key].append(getattr(rec, key))
                steps["up"].append(up_vector(batch.state))
                situation = batch.situation()
                bar.update(batch.trials)
    if not steps["dt"]:
        raise Interrupted(f"{setting.describe()}: stopped before its first control step; nothing to keep")
    record = {k: torch.stack(v).numpy() for k, v in steps.items()}
    episodes = episode_metrics(record["hit"], record["dt"], record["p"], record["goal"], record["v"],
                               record["a"], record["clearance"], batch.drone_radius)  # fmt: skip
    flown = len(steps["dt"])
    throws, hits = batch.launcher.throws.sum(1).tolist(), batch.throws_hit.tolist()
    for i, ep in enumerate(episodes):
        ep["trial"], ep["world_seed"], ep["steps"] = i, batch.world_seeds[i], flown
        ep["throws"], ep["throws_hit"] = int(throws[i]), int(hits[i])
    summary = summarize(episodes)
    summary.update(complete=flown == batch.steps, steps_flown=flown, steps=batch.steps)
    return Run(setting, summary, episodes, record, batch, time.perf_counter() - start)


def save(result: Run, out: str | Path) -> Path:
    """Write the run directory (``results.json``, ``episodes.npz``, ``scenes/``); returns ``results.json``."""
    out = Path(out)
    output_dir(out.parent)
    with atomic_directory(out) as tmp:  # a reader (or --resume) never sees half a run; --force replaces one
        output_dir(tmp / "scenes")
        _write_run(result, tmp)
    return out / "results.json"


def identity(setting: Setting) -> dict:
    """What decides a run's trials: equal identities give equal results on one host (``bench --resume``
    skips a setting whose saved run has it). The checkpoint counts by the digest of its weights."""
    from fly360.policies.checkpoint import digest

    s = setting.spec.resolved()
    doc = {
        "method": setting.method,
        "checkpoint_sha256": digest(setting.checkpoint) if setting.checkpoint is not None else None,
        "trials": setting.trials,
        "seed": setting.seed,
        "depth_noise": setting.depth_noise,
        "fast_policy": setting.fast_policy,
        "depth": setting.depth,
        "depth_checkpoint": setting.depth_checkpoint,
        "depth_height": setting.depth_height,
        "oracle_noise": setting.oracle_noise if setting.depth == "oracle" else None,
        **s.to_dict(),
    }
    return json.loads(json.dumps(doc))  # as a saved one reads back (tuples as lists)


def _write_run(result: Run, out: Path) -> None:
    b = result.batch
    for i, w in enumerate(b.worlds):
        save_scene(w, out / "scenes" / f"trial_{i:02d}.json")
    np.savez_compressed(out / "episodes.npz", **result.record)
    s = result.setting
    doc = {
        "format": FORMAT,
        "version": 1,
        "identity": identity(s),
        "setting": {
            "method": s.method,
            "checkpoint": s.checkpoint,
            "trials": s.trials,
            "depth_noise": s.depth_noise,
            "fast_policy": s.fast_policy,
            "fast_policy_conv_dtype": BENCH_CONV_DTYPE if s.fast_policy else None,
            "depth": s.depth,
            "depth_checkpoint": s.depth_checkpoint,
            "depth_height": s.depth_height,
            "oracle_noise": s.oracle_noise if s.depth == "oracle" else None,
            "reference": s.method in REFERENCES,
            **b.spec.to_dict(),
            "max_speed": b.spec.max_speed,
            "rate_hz": 1.0 / b.cfg.dt_mean,
            "steps": b.steps,
            "drone_radius": b.drone_radius,
            "safety_radius": b.safety_radius,
            "obstacle_speed": b.spec.launch_settings().speed,
            "label": s.label(),
        },  # fmt: skip
        "seeds": {"seed": s.seed, "world_seeds": b.world_seeds, "torch_seed": b.torch_seed},
        "summary": result.summary,
        "episodes": result.episodes,
        "layouts": [lay.to_dict() for lay in b.layouts],
        "launches": b.launcher.throws.sum(1).tolist(),
        "wall_s": round(result.wall_s, 3),
        "line": result.line(),
        "provenance": provenance(),
    }
    (out / "results.json").write_text(json.dumps(doc, indent=1))


def load_results(run_dir: str | Path) -> dict:
    """The parsed ``results.json`` of a run directory (clear error when it is not one)."""
    path = Path(run_dir) / "results.json"
    if not path.is_file():
        raise Fly360Error(f"{run_dir}: not a benchmark run directory (no results.json)")
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise Fly360Error(f"{path}: invalid JSON ({exc})") from None
    if doc.get("format") != FORMAT:
        raise Fly360Error(f"{path}: not a fly360 benchmark result (format {doc.get('format')!r})")
    return doc
