"""A short run really learns: the loss and the collision time on the fixed validation batch fall."""

from __future__ import annotations

from pathlib import Path

import pytest

from fly360.train.config import preset
from fly360.train.trainer import Trainer, set_threads


@pytest.mark.slow
def test_short_run_lowers_validation_loss_and_collisions(tmp_path: Path) -> None:
    """Hover among clutter (wind pushes an untrained drone into obstacles): 60 iterations must hold it better.

    Same seeds before and after (the validation batch is fixed); the run is deterministic on CPU, but any change
    of the floating-point order (an op fused, gradients summed in another order) sends it down another path, so
    the margins hold for more than one seed: seeds 0-3 measured a loss of 0.43-0.84x and a collision time of
    0.27-0.82x the untrained policy's, seed 0 (this test) 0.43x and 0.60x. (In denser clutter, 1.0-1.5, trained
    policies of four seeds all stayed at ~1.4 s of contact: some hover points there leave little room.)
    """
    set_threads(1)
    cfg = preset(
        "tiny", "fly360", policy_overrides={"height": 32, "width": 64, "pool": 2, "hidden": 64}, batch_size=16,
        rollout_steps=60, iterations=60, lr=5e-4, launch_count=(0, 1), episode_mix=(1.0, 0.0, 0.0),
        val_batch=12, val_steps=150, val_launch_count=0, val_goal_share=0.0, val_every=0, world_density=(0.6, 1.0),
    )  # fmt: skip
    trainer = Trainer(cfg, tmp_path / "run")
    before = trainer.validate()
    trainer.run(progress=False)
    after = trainer.validate()
    assert after["val_loss"] < 0.9 * before["val_loss"], (before, after)  # measured: 37.1 -> 16.0
    assert after["val_collision_time"] < 0.85 * before["val_collision_time"], (before, after)  # 1.68 -> 1.00 s
    assert after["val_success"] >= before["val_success"], (before, after)
