"""Teacher-student training: the oracle's labels, the DAgger rounds, imitation that learns, exact resume."""

import pytest
import torch

from fly360.errors import Fly360Error
from fly360.runs.threads import set_threads
from fly360.train.config import preset
from fly360.train.distill import Distiller

set_threads(1)


def tiny_distill(**changes):
    base = dict(trainer="distill", iterations=24, distill_rounds=2, distill_episodes=6, distill_steps=30,
                distill_window=12, distill_burn_in=3, batch_size=6, val_every=0, checkpoint_minutes=60.0)  # fmt: skip
    return preset("tiny", **{**base, **changes})


def test_collected_steps_carry_the_oracles_labels_and_the_students_pooled_input(tmp_path):
    d = Distiller(tiny_distill(policy_overrides={"height": 16, "width": 32, "hidden": 32, "pool": 2}), tmp_path)
    data = d.collect(0, episodes=3, beta=1.0)
    assert data["x"].shape == (3, 30, 1, 8, 16) and data["x"].dtype == torch.float16  # pooled by 2, no noise
    assert data["obs"].shape == (3, 30, 10) and data["accel"].shape == data["velocity"].shape == (3, 30, 3)
    # the velocity label is the true heading-frame velocity the observation also holds (components 3-5)
    assert torch.allclose(data["velocity"], data["obs"][..., 3:6], atol=1e-5)
    assert float(data["x"].float().abs().max()) <= 3 / 0.3 - 0.6 + 1e-3  # the encoding's range: noise-free
    assert float(data["accel"].abs().max()) <= d.teacher.settings.max_acceleration + 1e-4
    assert d.beta(0) == 1.0 and d.beta(1) == 0.0  # the teacher's share falls to 0 in the last round


def test_tiny_distill_run_lowers_the_imitation_loss_on_a_held_back_set(tmp_path):
    # No thrown spheres: the dodges are what a network this small cannot learn in seconds, and they would hide
    # the tracking and the stand-off from static clutter it does learn.
    cfg = tiny_distill(iterations=80, distill_rounds=1, lr=1e-2, lr_final_ratio=0.1, distill_episodes=8, batch_size=8,
                       launch_count=(0, 0))  # fmt: skip
    d = Distiller(cfg, tmp_path)
    held = d.collect(99, episodes=8, beta=1.0)  # teacher-flown episodes in other worlds, never trained on
    window = {k: v[:, :20] for k, v in held.items()}

    def held_loss() -> float:
        with torch.no_grad():
            return float(d.imitation_loss(window, 0, torch.Generator().manual_seed(0))["total"])

    before = held_loss()
    rows = d.run(progress=False)
    assert len(rows) == 80 and {"imitation_accel", "imitation_velocity", "dataset_steps"} <= set(rows[-1])
    assert held_loss() < 0.95 * before, (before, held_loss())


def test_rounds_aggregate_their_data_and_drop_the_oldest_beyond_the_bound(tmp_path):
    cfg = tiny_distill(iterations=30, distill_rounds=3, distill_max_steps=2 * 6 * 30)
    d = Distiller(cfg, tmp_path)
    d.run(progress=False)
    assert d.rounds_loaded == [1, 2] and d.dataset_steps == 2 * 6 * 30
    assert all(d.data_path(r).is_file() for r in range(3))  # every round's data is on disk
    assert [d.round_of(i) for i in (0, 9, 10, 29)] == [0, 0, 1, 2]


def test_a_killed_distill_run_resumes_to_the_same_weights(tmp_path):
    cfg = tiny_distill()
    whole = Distiller(cfg, tmp_path / "whole")
    whole.run(progress=False)
    part = Distiller(cfg, tmp_path / "part")
    part.run(until=12, progress=False)  # killed at the round boundary: round 1 is not collected yet
    assert not part.data_path(1).is_file()
    resumed = Distiller(cfg, tmp_path / "part", resume=True)
    assert resumed.iteration == 12 and resumed.rounds_loaded == [0]
    resumed.run(progress=False)
    for (name, a), b in zip(whole.policy.state_dict().items(), resumed.policy.state_dict().values(), strict=True):
        assert torch.equal(a, b), name


def test_distill_refuses_what_it_cannot_train(tmp_path):
    with pytest.raises(Fly360Error, match="distill_rounds"):
        tiny_distill(iterations=2, distill_rounds=3)
    with pytest.raises(Fly360Error, match="distill_beta"):
        tiny_distill(distill_beta=1.5)
    with pytest.raises(Fly360Error, match="unknown trainer"):
        tiny_distill(trainer="ppo")


def test_distill_throughput_benchmark_reports_both_rates():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).parents[1] / "benchmarks" / "distill_step.py"
    spec = importlib.util.spec_from_file_location("benchmarks_distill_step", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = module.measure("fly360", episodes=4, steps=6, batch=4, iterations=1, threads=1)
    assert out["collect_labelled_steps_per_s"] > 0 and out["train_samples_per_s"] > 0
    assert "cpu_flags" in out["machine"]


@pytest.mark.parametrize(
    ("method", "yaw"),
    [("zhang2025-cnn", "free"), ("fly360-planar", "fixed-random"), ("cube6", "fixed-random"),
     ("fisheye4", "fixed-random"), ("vit-lstm", "free"), ("fly360", "free")],
)  # fmt: skip
def test_every_depth_method_distils_with_its_own_rig_and_yaw(tmp_path, method, yaw):
    cfg = tiny_distill(method=method, yaw=yaw, iterations=2, distill_rounds=1, distill_episodes=2, distill_steps=10,
                       distill_window=6, distill_burn_in=2, batch_size=2)  # fmt: skip
    d = Distiller(cfg, tmp_path)
    before = [p.detach().clone() for p in d.policy.parameters()]
    rows = d.run(progress=False)
    assert len(rows) == 2 and all(torch.isfinite(torch.tensor(r["imitation_accel"])) for r in rows)
    data = d.data[0]
    assert data["x"].shape[:2] == (2, 10) and data["x"].shape[2:] == d.policy.spec.depth_shape[:1] + tuple(
        s // d.pool for s in d.policy.spec.depth_shape[1:])  # fmt: skip
    assert any(not torch.equal(a, b) for a, b in zip(before, d.policy.parameters(), strict=True))
