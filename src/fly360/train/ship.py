"""Turn a finished training run into a shipped checkpoint: the policy directory plus its provenance.

``weights/<name>/`` holds ``model.safetensors`` and ``config.json`` (loadable by ``fly360.policies.load`` and
``fly360 bench --checkpoint``) and ``training.json``: the run's full ``TrainConfig``, how far it got, how long
it took, its last validation figures and the commit of the code that trained it.
"""

from __future__ import annotations

import json
import shutil
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from fly360.errors import Fly360Error
from fly360.runs.checkpoint import atomic_directory
from fly360.runs.provenance import git_commit, machine
from fly360.train.checkpoint import CHECKPOINT_DIR, POLICY, POLICY_EMA, STATE_JSON, has_checkpoint

PROVENANCE = "training.json"
WEIGHTS = ("auto", "ema", "last")  # auto: the moving average where the run kept one, else the last weights


def provenance(run_dir: str | Path, weights: str = "last") -> dict[str, Any]:
    """What a shipped checkpoint says about the run that made it (``weights``: ``"last"`` or ``"ema"``)."""
    run = Path(run_dir)
    if not has_checkpoint(run):
        raise Fly360Error(f"{run}: no training checkpoint (expected {CHECKPOINT_DIR}/{STATE_JSON})")
    config = json.loads((run / "config.json").read_text())
    state = json.loads((run / CHECKPOINT_DIR / STATE_JSON).read_text())
    return {
        "method": config["method"],
        "preset": config["preset"],
        "yaw": config["yaw"],
        "seed": config["seed"],
        "iterations": int(state["iteration"]),
        "schedule_iterations": int(config["iterations"]),
        "wall_clock_min": round(float(state.get("elapsed_s", 0.0)) / 60.0, 1),
        "world_size": int(state.get("world_size", 1)),
        "weights": weights,  # "ema": the moving average of the weights; the validation figures are the last weights'
        "validation": state.get("last_val", {}),
        "shipped_from_commit": git_commit(run.resolve().parent),
        "shipped_utc": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "shipped_on": machine(),
        "config": config,
    }


def ship_run(run_dir: str | Path, dest: str | Path, *, allow_unfinished: bool = False, weights: str = "auto") -> Path:
    """Copy the run's policy to ``dest`` (replaced) with ``training.json``; refuses an unfinished run.

    ``weights``: ``"last"`` (the weights of the last step), ``"ema"`` (their moving average, kept by runs with
    ``ema_decay``) or ``"auto"`` (the average where there is one).
    """
    if weights not in WEIGHTS:
        raise Fly360Error(f"weights must be one of {', '.join(WEIGHTS)}, got {weights!r}")
    has_ema = (Path(run_dir) / CHECKPOINT_DIR / POLICY_EMA).is_dir()
    if weights == "ema" and not has_ema:
        raise Fly360Error(f"{run_dir}: the run kept no moving average of its weights (train with --set ema_decay=...)")
    chosen = "ema" if weights == "ema" or (weights == "auto" and has_ema) else "last"
    info = provenance(run_dir, chosen)
    if info["iterations"] < info["schedule_iterations"] and not allow_unfinished:
        raise Fly360Error(
            f"{run_dir}: stopped at iteration {info['iterations']} of {info['schedule_iterations']}; "
            "finish it with `fly360 train --out RUN --resume` (or pass --allow-unfinished)"
        )
    dest = Path(dest)
    with atomic_directory(dest) as tmp:  # an interrupted ship leaves the previous weights, never half of them
        shutil.copytree(Path(run_dir) / CHECKPOINT_DIR / (POLICY_EMA if chosen == "ema" else POLICY), tmp)
        (tmp / PROVENANCE).write_text(json.dumps(info, indent=2, sort_keys=True) + "\n")
    return dest
