"""Every policy shipped in ``weights/``: loads, carries its provenance, and flies the benchmark via the CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from fly360.bench.suites import find_checkpoints
from fly360.cli import main
from fly360.policies import load, read_config
from fly360.train.config import TrainConfig
from fly360.train.trainer import build_policy

WEIGHTS = Path(__file__).resolve().parents[1] / "weights"
SHIPPED = find_checkpoints(WEIGHTS) if WEIGHTS.is_dir() else {}


def test_the_main_weights_are_shipped() -> None:
    assert {"fly360", "zhang2025-cnn"} <= set(SHIPPED)  # the README's demo flies these two


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_policy_matches_its_training_run(name: str) -> None:
    folder = WEIGHTS / name
    training = json.loads((folder / "training.json").read_text())
    assert training["iterations"] == training["schedule_iterations"]  # a finished run
    cfg = TrainConfig.from_dict(training["config"])
    config = read_config(folder)
    assert config["method"] == cfg.method and config["overrides"] == build_policy(cfg).overrides
    assert name == cfg.method or name.startswith(cfg.method + "-")  # fly360-free-yaw: fly360 trained otherwise
    assert load(folder).num_parameters() == config["parameters"]


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_policy_flies_the_benchmark(name: str, tmp_path: Path) -> None:
    out = tmp_path / name
    argv = ["bench", "--checkpoint", str(WEIGHTS / name), "--task", "hover", "--env", "park",
            "--trials", "1", "--duration", "1", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    doc = json.loads((out / "results.json").read_text())
    assert doc["setting"]["checkpoint"] == str(WEIGHTS / name)
    assert doc["setting"]["method"] == name  # the label comes from the checkpoint (fly360-free-yaw too)
    assert all(math.isfinite(ep["collision_time"]) for ep in doc["episodes"])
