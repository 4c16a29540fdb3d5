"""Turn a finished training run into a shipped checkpoint: the policy directory plus its provenance.

``weights/<name>/`` holds ``model.safetensors`` and ``config.json`` (loadable by ``fly360.policies.load`` and
``fly360 bench --checkpoint``) and ``training.json``: the run's full ``TrainConfig``, how far it got, how long
it took, its last validation figures and the commit of the code that trained it.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from fly360.errors import Fly360Error
from fly360.train.checkpoint import CHECKPOINT_DIR, STATE_JSON, atomic_directory, has_checkpoint

PROVENANCE = "training.json"


def _commit(cwd: Path) -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        return None
    return out.stdout.strip() or None


def provenance(run_dir: str | Path) -> dict[str, Any]:
    """What a shipped checkpoint says about the run that made it."""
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
        "validation": state.get("last_val", {}),
        "shipped_from_commit": _commit(run.resolve().parent),
        "shipped_utc": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "config": config,
    }


def ship_run(run_dir: str | Path, dest: str | Path, *, allow_unfinished: bool = False) -> Path:
    """Copy the run's policy to ``dest`` (replaced) with ``training.json``; refuses an unfinished run."""
    info = provenance(run_dir)
    if info["iterations"] < info["schedule_iterations"] and not allow_unfinished:
        raise Fly360Error(
            f"{run_dir}: stopped at iteration {info['iterations']} of {info['schedule_iterations']}; "
            "finish it with `fly360 train --out RUN --resume` (or pass --allow-unfinished)"
        )
    dest = Path(dest)
    with atomic_directory(dest) as tmp:  # an interrupted ship leaves the previous weights, never half of them
        shutil.copytree(Path(run_dir) / CHECKPOINT_DIR / "policy", tmp)
        (tmp / PROVENANCE).write_text(json.dumps(info, indent=2, sort_keys=True) + "\n")
    return dest
