"""A short run really learns: the loss and the collision time on the fixed validation batch fall."""

from __future__ import annotations

from pathlib import Path

import pytest

from fly360.train.config import preset
from fly360.train.trainer import Trainer, set_threads


@pytest.mark.slow
def test_short_run_lowers_validation_loss_and_collisions(tmp_path: Path) -> None:
    """Hover in dense clutter (wind pushes an untrained drone into obstacles): 60 iterations must hold it.

    Same seeds before and after (the validation batch is fixed); the run is deterministic on CPU.
    """
    set_threads(1)
    cfg = preset(
        "tiny", "fly360", policy_overrides={"height": 32, "width": 64, "pool": 2, "hidden": 64}, batch_size=8,
        rollout_steps=60, iterations=60, lr=1e-3, launch_count=(0, 1), episode_mix=(1.0, 0.0, 0.0),
        val_batch=12, val_steps=150, val_launch_count=0, val_goal_share=0.0, val_every=0, world_density=(1.0, 1.5),
    )  # fmt: skip
    trainer = Trainer(cfg, tmp_path / "run")
    before = trainer.validate()
    trainer.run(progress=False)
    after = trainer.validate()
    assert after["val_loss"] < 0.75 * before["val_loss"], (before, after)  # measured: 37.7 -> 25.2
    assert after["val_collision_time"] < 0.92 * before["val_collision_time"], (before, after)
    assert after["val_success"] >= before["val_success"], (before, after)
