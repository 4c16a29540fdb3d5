"""The privileged reference's routing round static geometry."""

from __future__ import annotations

import torch

from fly360.control import OracleController, _candidates, _static
from fly360.scene.primitives import Box, Plane, Scene, SceneBatch
from fly360.sim import reset
from fly360.sim.config import SimConfig


def _every_candidate(oracle: OracleController, state, wanted, scenes) -> torch.Tensor:
    """Brute force: the route's choice with every candidate evaluated in every environment."""
    cand = _candidates(wanted)
    gap = oracle._gaps(state.p, state.v, cand, _static(scenes))
    cost = ((cand - wanted[:, None]) ** 2).sum(-1)
    cost = torch.where(gap >= oracle.settings.route_clearance, cost, 1e6 - gap.clamp(max=1e3))
    return cand[torch.arange(len(wanted)), cost.argmin(1)]


def test_route_keeps_a_clear_wanted_velocity_and_turns_round_a_wall() -> None:
    wall = Scene(name="wall", ground=Plane(0.0), boxes=[Box((3.0, 0.0, 2.0), (0.2, 1.5, 2.0))])
    scenes = SceneBatch.from_scenes([wall] * 4)
    start = torch.tensor([[1.0, 0.0, 1.5], [0.0, 0.0, 1.5], [0.0, 5.0, 1.5], [2.0, 0.0, 1.5]])
    state = reset(start, SimConfig(randomize=False), yaw=torch.zeros(4))
    wanted = torch.tensor([[3.0, 0.0, 0.0], [0.0, 2.0, 0.0], [2.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    oracle = OracleController()
    got = oracle.route(state, wanted, scenes)
    assert torch.equal(got, _every_candidate(oracle, state, wanted, scenes))  # the same choice, cheaper
    assert torch.equal(got[[1, 2]], wanted[[1, 2]])  # clear flights keep the wanted velocity
    assert not torch.equal(got[0], wanted[0]) and abs(float(got[0, 1])) + abs(float(got[0, 2])) > 0.1  # turns
    gaps = oracle._gaps(state.p, state.v, got[:, None], _static(scenes))[:, 0]
    assert bool((gaps[:3] >= oracle.settings.route_clearance).all())
