"""Training loss terms against direct formulas."""

from __future__ import annotations

import math

import pytest
import torch

from fly360.errors import Fly360Error
from fly360.train.losses import LossWeights, causal_moving_average, rollout_loss


def test_moving_average_matches_loop() -> None:
    x = torch.randn(50, 3, 2, dtype=torch.float64)
    out = causal_moving_average(x, 30)
    for t in (0, 5, 29, 30, 49):
        assert torch.allclose(out[t], x[max(0, t - 29) : t + 1].mean(0))
    assert torch.allclose(causal_moving_average(x[:4], 30)[3], x[:4].mean(0))


def _rollout(t=40, b=3):
    g = torch.Generator().manual_seed(0)
    return dict(
        velocity=torch.randn(t, b, 3, generator=g, dtype=torch.float64),
        target_velocity=torch.randn(t, b, 3, generator=g, dtype=torch.float64),
        clearance=torch.rand(t, b, generator=g, dtype=torch.float64) * 2 - 0.5,
        approach_speed=torch.rand(t, b, generator=g, dtype=torch.float64) * 3,
        acceleration=torch.randn(t, b, 3, generator=g, dtype=torch.float64),
        velocity_estimate=torch.randn(t, b, 3, generator=g, dtype=torch.float64),
        dt=torch.full((t, b), 1 / 15, dtype=torch.float64),
    )


def test_terms_match_paper_formulas() -> None:
    r = _rollout()
    terms = rollout_loss(**r)
    v_to = r["approach_speed"].clamp_min(1.0)
    d = r["clearance"]
    assert math.isclose(terms["avoid"].item(), 1.5 * float(((1 - d).clamp_min(0) ** 2 * v_to).mean()), rel_tol=1e-12)
    softplus = torch.log1p(torch.exp(-32 * d))
    assert math.isclose(terms["collide"].item(), 2.0 * float((softplus * v_to).mean()), rel_tol=1e-9)
    a = r["acceleration"]
    assert math.isclose(terms["acceleration"].item(), 0.01 * float((a**2).sum(-1).mean()), rel_tol=1e-12)
    previous = torch.cat([torch.zeros_like(a[:1]), a[:-1]])  # the drone starts commanding hover (a = 0)
    jerk = ((a - previous) * 15) ** 2
    assert math.isclose(terms["jerk"].item(), 0.001 * float(jerk.sum(-1).mean()), rel_tol=1e-12)
    vp = ((r["velocity_estimate"] - r["velocity"]) ** 2).sum(-1).mean()
    assert math.isclose(terms["velocity_prediction"].item(), 2.0 * float(vp), rel_tol=1e-12)
    # tracking: smooth L1 (beta 1) of the 30-step average against the target
    diff = (causal_moving_average(r["velocity"], 30) - r["target_velocity"]).abs()
    huber = torch.where(diff < 1, 0.5 * diff**2, diff - 0.5).sum(-1).mean()
    assert math.isclose(terms["tracking"].item(), float(huber), rel_tol=1e-12)
    assert set(terms) == {"tracking", "avoid", "collide", "acceleration", "jerk", "velocity_prediction", "total"}
    parts = sum(v for k, v in terms.items() if k != "total")
    assert torch.isclose(terms["total"], parts)


def test_approach_speed_carries_no_gradient_and_clearance_does() -> None:
    r = _rollout()
    r["approach_speed"].requires_grad_(True)
    r["clearance"].requires_grad_(True)
    rollout_loss(**r)["total"].backward()
    assert r["approach_speed"].grad is None or torch.all(r["approach_speed"].grad == 0)
    # pushing clearance up lowers the safety terms
    assert torch.all(r["clearance"].grad <= 0) and r["clearance"].grad.abs().sum() > 0


@pytest.mark.parametrize("form", ["paper", "lineage"])
def test_tracking_takes_its_gradient_through_the_velocity_not_the_target(form: str) -> None:
    r = {k: v.clone().requires_grad_(k in ("velocity", "target_velocity")) for k, v in _rollout().items()}
    rollout_loss(**r, weights=LossWeights(tracking_form=form))["tracking"].backward()
    assert r["target_velocity"].grad is None or torch.all(r["target_velocity"].grad == 0)
    assert r["velocity"].grad is not None and r["velocity"].grad.abs().sum() > 0


def test_weights_scale_terms() -> None:
    r = _rollout()
    base = rollout_loss(**r)
    doubled = rollout_loss(**r, weights=LossWeights(avoid=3.0, tracking=0.0))
    assert torch.isclose(doubled["avoid"], 2 * base["avoid"])
    assert doubled["tracking"] == 0


def test_lineage_tracking_form_is_the_leading_window_against_the_target_now() -> None:
    r = _rollout(t=40, b=3)
    terms = rollout_loss(**r, weights=LossWeights(tracking_form="lineage"))
    v, target = r["velocity"], r["target_velocity"]
    errors = [torch.linalg.vector_norm(v[t : t + 30].mean(0) - target[t], dim=-1) for t in range(40 - 29)]
    e = torch.stack(errors)  # (11, B): every step with a whole window of 30 ahead
    expected = torch.where(e < 1, 0.5 * e**2, e - 0.5).mean()
    assert math.isclose(terms["tracking"].item(), float(expected), rel_tol=1e-12)
    paper = rollout_loss(**r)
    for k in ("avoid", "collide", "acceleration", "jerk", "velocity_prediction"):
        assert torch.equal(terms[k], paper[k])
    with pytest.raises(ValueError, match="whole rollout"):
        rollout_loss(**r, weights=LossWeights(tracking_form="lineage"), context=5)
    with pytest.raises(ValueError, match="at least 30 steps"):
        rollout_loss(**_rollout(t=20), weights=LossWeights(tracking_form="lineage"))
    with pytest.raises(Fly360Error, match="tracking_form"):
        LossWeights(tracking_form="future")
    with pytest.raises(Fly360Error, match="tracking_form"):  # retired: the lineage form in hover episodes only
        LossWeights(tracking_form="hover-lineage")


def test_lineage_form_charges_less_for_a_step_aside_that_comes_back() -> None:
    """Hovering at the origin, the drone steps 0.5 m aside and back (1 s each way): the paper's form compares the
    target that then points back with the velocities that led out, the lineage's the target before the step
    with the velocities of the step and the return, which cancel."""
    dt, steps = 1 / 15, 120
    v = torch.zeros(steps, 1, 3, dtype=torch.float64)
    v[30:45, 0, 1], v[45:60, 0, 1] = 0.5, -0.5
    p = torch.cumsum(v * dt, 0)
    target = -p / torch.linalg.vector_norm(p, dim=-1, keepdim=True).clamp_min(1.0)  # goal - p, clipped at 1 m/s
    r = {**_rollout(t=steps, b=1), "velocity": v, "target_velocity": target}
    paper = rollout_loss(**r)["tracking"].item()
    lineage = rollout_loss(**r, weights=LossWeights(tracking_form="lineage"))["tracking"].item()
    assert lineage < 0.5 * paper, (lineage, paper)
