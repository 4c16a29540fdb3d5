"""A short run really learns: the loss and the collision time on the fixed validation batch fall."""

from __future__ import annotations

from pathlib import Path

import pytest

from fly360.runs.threads import set_threads
from fly360.train.config import preset
from fly360.train.trainer import Trainer


@pytest.mark.slow
def test_short_run_lowers_validation_loss_and_collisions(tmp_path: Path) -> None:
    """Hover among clutter (wind pushes an untrained drone into obstacles): 60 iterations must hold it better.

    Same seeds before and after (the validation batch is fixed); the run is deterministic on CPU, but any change
    of the floating-point order (an op fused, gradients summed in another order) sends it down another path, so
    the margins hold for more than one seed. Seeds 0-3 measured a loss of 0.43-0.74x and a collision time of
    0.28-0.79x the untrained policy's; seed 1 (this test) 0.44x and 0.28x. (In denser clutter, 1.0-1.5, trained
    policies of four seeds all stayed at ~1.4 s of contact: some hover points there leave little room.)
    """
    set_threads(1)
    cfg = preset(
        "tiny", "fly360", policy_overrides={"height": 32, "width": 64, "pool": 2, "hidden": 64}, batch_size=16,
        rollout_steps=60, iterations=60, lr=5e-4, launch_count=(0, 1), episode_mix=(1.0, 0.0, 0.0),
        val_batch=12, val_steps=150, val_launch_count=0, val_goal_share=0.0, val_every=0, world_density=(0.6, 1.0),
        seed=1,
    )  # fmt: skip
    trainer = Trainer(cfg, tmp_path / "run")
    before = trainer.validate()
    trainer.run(progress=False)
    after = trainer.validate()
    assert after["val_loss"] < 0.9 * before["val_loss"], (before, after)  # measured: 29.0 -> 12.8
    assert after["val_collision_time"] < 0.85 * before["val_collision_time"], (before, after)  # 2.64 -> 0.73 s
    assert after["val_success"] >= before["val_success"], (before, after)
