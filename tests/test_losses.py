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


def test_weights_scale_terms() -> None:
    r = _rollout()
    base = rollout_loss(**r)
    doubled = rollout_loss(**r, weights=LossWeights(avoid=3.0, tracking=0.0))
    assert torch.isclose(doubled["avoid"], 2 * base["avoid"])
    assert doubled["tracking"] == 0


def test_path_term_is_off_by_default_and_follows_its_formula() -> None:
    r = _rollout()
    assert rollout_loss(**r)["path"] == 0  # the paper's objective: no inputs needed
    with pytest.raises(ValueError, match="path_clearance"):
        rollout_loss(**r, weights=LossWeights(path=1.0))
    g = torch.Generator().manual_seed(2)
    shape = r["clearance"].shape
    path = torch.randn(shape, generator=g, dtype=torch.float64)
    path[::3] = math.inf  # no sphere due at those steps
    speed = 4 * torch.rand(shape, generator=g, dtype=torch.float64)
    terms = rollout_loss(**r, weights=LossWeights(path=0.7), path_clearance=path, path_speed=speed)
    expected = 0.7 * float(((1 - path).clamp_min(0) ** 2 * speed.clamp_min(1.0)).mean())
    assert math.isclose(terms["path"].item(), expected, rel_tol=1e-12) and expected > 0
    assert torch.isclose(terms["total"], sum(v for k, v in terms.items() if k != "total"))


def test_pull_term_is_the_missing_half_of_the_full_tracking_gradient() -> None:
    r = _rollout()
    assert rollout_loss(**r)["pull"] == 0
    on = {k: v.clone().requires_grad_(k in ("velocity", "target_velocity")) for k, v in r.items()}
    terms = rollout_loss(**on, weights=LossWeights(pull=1.0))
    assert math.isclose(terms["pull"].item(), terms["tracking"].item(), rel_tol=1e-12)  # the same value
    (terms["tracking"] + terms["pull"]).backward()
    full = {k: v.clone().requires_grad_(k in ("velocity", "target_velocity")) for k, v in r.items()}
    diff = causal_moving_average(full["velocity"], 30) - full["target_velocity"]
    torch.nn.functional.smooth_l1_loss(diff, torch.zeros_like(diff), reduction="none").sum(-1).mean().backward()
    for k in ("velocity", "target_velocity"):
        torch.testing.assert_close(on[k].grad, full[k].grad)
    # the tracking term alone takes no gradient through the target
    alone = {k: v.clone().requires_grad_(k in ("velocity", "target_velocity")) for k, v in r.items()}
    rollout_loss(**alone)["total"].backward()
    assert alone["target_velocity"].grad is None or torch.all(alone["target_velocity"].grad == 0)


def test_hover_tracking_scales_the_tracking_term_of_hover_episodes_only() -> None:
    r = _rollout(b=3)
    hover = torch.tensor([True, False, True])
    with pytest.raises(ValueError, match="hover"):
        rollout_loss(**r, weights=LossWeights(hover_tracking=0.5))
    assert torch.equal(rollout_loss(**r, hover=hover)["tracking"], rollout_loss(**r)["tracking"])  # 1: the paper
    diff = (causal_moving_average(r["velocity"], 30) - r["target_velocity"]).abs()
    per_step = torch.where(diff < 1, 0.5 * diff**2, diff - 0.5).sum(-1)  # (T, B)
    expected = (0.5 * per_step[:, 0] + per_step[:, 1] + 0.5 * per_step[:, 2]).mean() / 3
    terms = rollout_loss(**r, weights=LossWeights(hover_tracking=0.5, pull=1.0), hover=hover)
    assert math.isclose(terms["tracking"].item(), float(expected), rel_tol=1e-12)
    assert math.isclose(terms["pull"].item(), float(expected), rel_tol=1e-12)  # the pull term scaled alike
    others = rollout_loss(**r)
    for k in ("avoid", "collide", "jerk", "velocity_prediction"):
        assert torch.equal(terms[k], others[k])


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


def test_hover_lineage_form_scores_hover_episodes_by_the_lineage_and_the_others_by_the_paper() -> None:
    """Each episode's tracking term is the mean over its own scored steps (11 leading windows or all 40 steps),
    then the batch mean: the per-episode terms of the two forms, picked by ``hover``."""
    r = _rollout(t=40, b=3)
    hover = torch.tensor([True, False, True])
    with pytest.raises(ValueError, match="needs hover"):
        rollout_loss(**r, weights=LossWeights(tracking_form="hover-lineage"))
    v, target = r["velocity"], r["target_velocity"]
    e = torch.stack([torch.linalg.vector_norm(v[t : t + 30].mean(0) - target[t], dim=-1) for t in range(11)])
    lineage = torch.where(e < 1, 0.5 * e**2, e - 0.5).mean(0)  # (B,)
    diff = (causal_moving_average(v, 30) - target).abs()
    paper = torch.where(diff < 1, 0.5 * diff**2, diff - 0.5).sum(-1).mean(0)  # (B,)
    weights = LossWeights(tracking_form="hover-lineage", hover_tracking=0.5, pull=1.0)
    terms = rollout_loss(**r, weights=weights, hover=hover)
    expected = (0.5 * lineage[0] + paper[1] + 0.5 * lineage[2]) / 3
    assert math.isclose(terms["tracking"].item(), float(expected), rel_tol=1e-12)
    assert math.isclose(terms["pull"].item(), float(expected), rel_tol=1e-12)
    everywhere = {"lineage": torch.ones(3, dtype=torch.bool), "paper": torch.zeros(3, dtype=torch.bool)}
    for form, mask in everywhere.items():  # all hover: the lineage form; none: the paper's
        mixed = rollout_loss(**r, weights=LossWeights(tracking_form="hover-lineage"), hover=mask)["tracking"]
        alone = rollout_loss(**r, weights=LossWeights(tracking_form=form))["tracking"]
        assert math.isclose(mixed.item(), alone.item(), rel_tol=1e-12)
    with pytest.raises(ValueError, match="whole rollout"):
        rollout_loss(**r, weights=LossWeights(tracking_form="hover-lineage"), hover=hover, context=5)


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
