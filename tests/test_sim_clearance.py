"""Clearance along a step, approach speed, collision response, moving obstacles."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch

from fly360.errors import Fly360Error
from fly360.scene import Box, Cylinder, Plane, Scene, SceneBatch, Sphere
from fly360.scene.distance import nearest_obstacle, signed_distance
from fly360.sim import SimConfig, clearance, reset, resolve_collisions, sample_dt, step

F64 = torch.float64


def _random_scene(gen: torch.Generator, n: int = 12, moving: bool = False, spacing: float = 0.0) -> Scene:
    """Random primitives in a 16 m square; with ``spacing`` their bounding spheres stay that far apart."""

    def r(lo: float, hi: float) -> float:
        return lo + (hi - lo) * float(torch.rand((), generator=gen))

    def vel() -> tuple[float, float, float]:
        return (r(-3, 3), r(-3, 3), r(-1, 1)) if moving else (0.0, 0.0, 0.0)

    scene = Scene(ground=Plane(0.0))
    placed: list[tuple[tuple[float, float, float], float]] = []
    while scene.num_primitives < n:
        kind = int(torch.randint(3, (), generator=gen))
        centre = (r(-8, 8), r(-8, 8), r(1.5, 5))
        if kind == 0:
            prim, bound = Sphere(centre, r(0.3, 1.2), velocity=vel()), 1.2
        elif kind == 1:
            prim = Cylinder(
                centre, r(0.1, 0.6), r(0.3, 1.2), "xyz"[int(torch.randint(3, (), generator=gen))], velocity=vel()
            )
            bound = math.hypot(0.6, 1.2)
        else:
            prim = Box(centre, (r(0.1, 1.0), r(0.1, 1.0), r(0.1, 1.0)), r(-3, 3), velocity=vel())
            bound = math.sqrt(3.0)
        if spacing and any(math.dist(centre, c) < bound + b + spacing for c, b in placed):
            continue
        if spacing and centre[2] - bound < spacing:
            continue
        placed.append((centre, bound))
        {Sphere: scene.spheres, Cylinder: scene.cylinders, Box: scene.boxes}[type(prim)].append(prim)
    return scene


@pytest.mark.parametrize("moving", [False, True])
def test_clearance_against_dense_sampling_along_the_path(moving: bool) -> None:
    gen = torch.Generator().manual_seed(11 + moving)
    b, substeps = 24, 8
    batch = SceneBatch.from_scenes([_random_scene(gen, moving=moving) for _ in range(b)])
    p_prev = (torch.rand(b, 3, generator=gen, dtype=F64) - 0.5) * torch.tensor([14.0, 14.0, 4.0]) + 3.0 * torch.tensor(
        [0, 0, 1.0]
    )
    p_next = p_prev + torch.randn(b, 3, generator=gen, dtype=F64) * 1.5
    dt = torch.full((b,), 1.0 / 15.0, dtype=F64) if moving else None
    got = clearance(p_prev, p_next, batch, substeps=substeps, dt=dt)
    s = torch.linspace(0, 1, 2001, dtype=F64)
    dense_pts = p_prev[:, None] + s[None, :, None] * (p_next - p_prev)[:, None]
    times = None if dt is None else (s[None] - 1) * dt[:, None]
    dense = nearest_obstacle(dense_pts, batch, times).distance
    every = 2000 // substeps
    assert torch.allclose(got.distance, dense[:, ::every].min(1).values, atol=1e-5)  # exactly the sub-points
    assert (got.distance >= dense.min(1).values - 1e-5).all()
    # 1-Lipschitz distance: between sub-points it cannot dip more than half a sub-step (plus obstacle motion)
    speed = 3.0 * math.sqrt(2) + 1 if moving else 0.0
    slack = ((p_next - p_prev).norm(dim=-1) + speed / 15.0) / (2 * substeps)
    assert (got.distance <= dense.min(1).values + slack + 1e-5).all()
    # the reported nearest point / normal belong to the critical sub-point
    k = (got.fraction * substeps).round().long()
    x = p_prev + got.fraction[:, None] * (p_next - p_prev)
    assert torch.equal(k * every, dense[:, ::every].argmin(1) * every)
    assert torch.allclose(((x - got.point) * got.normal).sum(-1), got.distance, atol=1e-5)


def test_clearance_gradient_is_the_normal() -> None:
    """Autograd (nearest point held constant) against central differences of the true clearance."""
    gen = torch.Generator().manual_seed(13)
    b = 16
    batch = SceneBatch.from_scenes([_random_scene(gen) for _ in range(b)])
    p_prev = (torch.rand(b, 3, generator=gen, dtype=F64) - 0.5) * torch.tensor([14.0, 14.0, 4.0]) + torch.tensor(
        [0, 0, 3.0]
    )
    p_next = p_prev + torch.randn(b, 3, generator=gen, dtype=F64)
    p_prev.requires_grad_(True)
    p_next.requires_grad_(True)
    cl = clearance(p_prev, p_next, batch, substeps=4)
    g_prev, g_next = torch.autograd.grad(cl.distance.sum(), (p_prev, p_next))

    def true_clearance(a: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        s = torch.linspace(0, 1, 5, dtype=F64)
        return signed_distance(a[:, None] + s[None, :, None] * (c - a)[:, None], batch).min(1).values

    eps = 1e-6
    for i in range(3):
        e = torch.zeros(3, dtype=F64)
        e[i] = eps
        with torch.no_grad():
            fd_prev = (true_clearance(p_prev + e, p_next) - true_clearance(p_prev - e, p_next)) / (2 * eps)
            fd_next = (true_clearance(p_prev, p_next + e) - true_clearance(p_prev, p_next - e)) / (2 * eps)
        assert torch.allclose(g_prev[:, i], fd_prev, atol=1e-6)
        assert torch.allclose(g_next[:, i], fd_next, atol=1e-6)
    f = cl.fraction[:, None]
    assert torch.allclose(g_next, f * cl.normal, atol=1e-12) and torch.allclose(g_prev, (1 - f) * cl.normal, atol=1e-12)


def test_approach_speed() -> None:
    wall = Box((5.0, 0.0, 2.0), (0.5, 5.0, 2.0))
    ball = Sphere((0.0, 5.0, 2.0), 0.5, velocity=(0.0, -3.0, 0.0))  # flies at the drone
    batch = SceneBatch.from_scenes([Scene(ground=None, boxes=[wall]), Scene(ground=None, spheres=[ball])])
    p = torch.tensor([[2.0, 0.0, 2.0], [0.0, 0.0, 2.0]], dtype=F64)
    cl = clearance(p, p, batch)
    assert torch.allclose(cl.distance, torch.tensor([2.5, 4.5], dtype=F64))
    v = torch.tensor([[2.0, 1.0, 0.0], [0.0, 0.0, 0.0]], dtype=F64)
    assert torch.allclose(cl.approach_speed(v), torch.tensor([2.0, 3.0], dtype=F64))
    v_away = torch.tensor([[-2.0, 1.0, 0.0], [0.0, -4.0, 0.0]], dtype=F64)  # the drone outruns the ball
    assert torch.allclose(cl.approach_speed(v_away), torch.zeros(2, dtype=F64))
    v_req = v.clone().requires_grad_(True)
    assert not cl.approach_speed(v_req).requires_grad  # v_to carries no gradient


def test_thin_wall_cannot_be_tunnelled() -> None:
    """At 15 m/s a 1 m step crosses a 10 cm wall: both ends are clear, the clearance is not."""
    wall = Box((5.0, 0.0, 2.0), (0.05, 3.0, 2.0))
    batch = SceneBatch.from_scenes([Scene(boxes=[wall])])
    p_prev, p_next = torch.tensor([[4.47, 0.0, 2.0]], dtype=F64), torch.tensor([[5.47, 0.0, 2.0]], dtype=F64)
    assert (signed_distance(torch.stack([p_prev, p_next], 1), batch) > 0.4).all()
    assert clearance(p_prev, p_next, batch, substeps=10).distance < 0
    # Evaluation: simulate the drone at 15 m/s into the wall with collision response.
    cfg = SimConfig(randomize=False, drag_nominal=0.0)
    r = 0.2
    state = reset(torch.tensor([[2.0, 0.0, 2.0]], dtype=F64), cfg, v=torch.tensor([[15.0, 0.0, 0.0]], dtype=F64))
    zero = torch.zeros(1, 3, dtype=F64)
    hits = 0
    for _ in range(10):
        p_prev = state.p
        state = step(state, zero, zero, None, 1 / 15, cfg)
        state = resolve_collisions(state, batch, r, p_prev=p_prev, substeps=4)
        hits += int(state.in_collision)
        assert state.p[0, 0] <= 4.95 - r + 1e-9  # never beyond the front face
    assert hits >= 1 and abs(float(state.collision_time) - hits / 15) < 1e-12
    assert state.v[0, 0] <= 1e-9  # inward velocity gone
    assert torch.allclose(signed_distance(state.p[:, None], batch), torch.tensor([[r]], dtype=F64), atol=1e-6)


def test_no_penetration_after_collision_response() -> None:
    gen = torch.Generator().manual_seed(17)
    b, r = 48, 0.25
    batch = SceneBatch.from_scenes([_random_scene(gen, n=6, moving=True, spacing=2 * r + 0.1) for _ in range(b)])
    # start every drone at (or inside) an obstacle: put it near a primitive's centre
    centres = torch.cat([batch.sphere_center, batch.cylinder_center, batch.box_center], 1).double()
    valid = torch.cat(batch.masks(), 1)
    pick = torch.multinomial(valid.double(), 1, generator=gen)[:, 0]
    p = centres[torch.arange(b), pick] + 0.3 * torch.randn(b, 3, generator=gen, dtype=F64)
    v = torch.randn(b, 3, generator=gen, dtype=F64) * 3
    state = replace(reset(p, SimConfig(randomize=False), v=v), dt=torch.full((b,), 1 / 15, dtype=F64))
    before = signed_distance(p[:, None], batch)[:, 0]
    assert (before < r).float().mean() > 0.8
    out = resolve_collisions(state, batch, r)
    after = nearest_obstacle(out.p[:, None], batch)
    assert (after.distance[:, 0] >= r - 1e-6).all()
    assert torch.equal(out.in_collision, before < r - 1e-4)
    assert torch.allclose(out.collision_time, out.in_collision.double() / 15)
    # no velocity component into the obstacle it touches (relative to the obstacle's own velocity)
    touching = (after.distance[:, 0] - r).abs() < 1e-6
    rel = ((out.v - after.velocity[:, 0]) * after.normal[:, 0]).sum(-1)
    assert touching.sum() > 0.8 * b and (rel[touching] >= -1e-9).all()
    # drones that were free are untouched
    free = before >= r
    assert torch.equal(out.p[free], p[free]) and torch.equal(out.v[free], v[free])


def test_inward_velocity_removed_relative_to_a_moving_obstacle() -> None:
    wall = Box((5.0, 0.0, 2.0), (0.5, 3.0, 2.0), velocity=(-1.0, 0.0, 0.0))  # wall advancing at 1 m/s
    batch = SceneBatch.from_scenes([Scene(ground=None, boxes=[wall])] * 3)
    p = torch.tensor([[4.4, 0.0, 2.0]] * 3, dtype=F64)  # 0.1 m from the face, radius 0.3
    v = torch.tensor([[3.0, 1.0, -0.5], [-0.5, 1.0, 0.0], [-2.0, 0.0, 0.0]], dtype=F64)
    state = replace(reset(p, SimConfig(randomize=False), v=v), dt=torch.full((3,), 0.1, dtype=F64))
    out = resolve_collisions(state, batch, 0.3)
    assert torch.allclose(out.p, torch.tensor([[4.2, 0.0, 2.0]] * 3, dtype=F64))
    # x velocity at least the wall's -1 m/s; tangential components kept; a drone already leaving is untouched
    expected = torch.tensor([[-1.0, 1.0, -0.5], [-1.0, 1.0, 0.0], [-2.0, 0.0, 0.0]], dtype=F64)
    assert torch.allclose(out.v, expected)
    assert out.in_collision.all()


def test_moving_obstacle_moves_as_specified_and_pushes_the_drone() -> None:
    """A ball launched at a hovering drone at 5 m/s: obstacles follow c0 + v t, the drone is shoved, not entered."""
    cfg = SimConfig(randomize=False)
    ball = Sphere((-4.0, 0.0, 2.0), 0.5, velocity=(5.0, 0.0, 0.0))
    crate = Box((0.0, 6.0, 1.0), (0.5, 0.5, 0.5), 0.4, velocity=(0.0, -0.5, 0.25))
    scenes = SceneBatch.from_scenes([Scene(spheres=[ball], boxes=[crate])]).to("cpu")
    r = 0.2
    state = reset(torch.tensor([[0.0, 0.0, 2.0]], dtype=F64), cfg)
    gen = torch.Generator().manual_seed(19)
    jitter = SimConfig()
    t = expected_ct = 0.0
    hits = 0
    zero = torch.zeros(1, 3, dtype=F64)
    for _ in range(30):
        dt = sample_dt(1, jitter, generator=gen, dtype=F64)
        p_prev = state.p
        state = step(state, zero, torch.zeros(1, 3, dtype=F64), None, dt, cfg)
        scenes = scenes.moved(dt)
        t += float(dt)
        state = resolve_collisions(state, scenes, r, p_prev=p_prev)
        hits += int(state.in_collision)
        expected_ct += float(dt) * int(state.in_collision)
        assert signed_distance(state.p[:, None], scenes) >= r - 1e-5
    assert torch.allclose(
        scenes.sphere_center[0, 0].double(), torch.tensor([-4.0 + 5.0 * t, 0.0, 2.0], dtype=F64), atol=1e-4
    )
    assert torch.allclose(
        scenes.box_center[0, 0].double(), torch.tensor([0.0, 6.0 - 0.5 * t, 1.0 + 0.25 * t], dtype=F64), atol=1e-4
    )
    assert 0 < hits < 30 and abs(float(state.collision_time) - expected_ct) < 1e-12
    assert state.p[0, 0] > 1.0  # carried along by the ball


def test_bad_input_refused() -> None:
    batch = SceneBatch.from_scenes([Scene()])
    with pytest.raises(Fly360Error, match="substeps"):
        clearance(torch.zeros(1, 3), torch.zeros(1, 3), batch, substeps=0)
    with pytest.raises(Fly360Error, match="p_prev"):
        clearance(torch.zeros(1, 3), torch.zeros(2, 3), batch)
