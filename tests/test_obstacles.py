"""Task-driven moving obstacles: slots, re-aiming, and launch geometry."""

from __future__ import annotations

import math

import torch

from fly360.scene import Scene, SceneBatch, Sphere
from fly360.sim.obstacles import add_spheres, launch_toward, random_directions, set_spheres


def _batch() -> SceneBatch:
    a = Scene(spheres=[Sphere((1.0, 2.0, 3.0), 0.5)])
    b = Scene(spheres=[Sphere((4.0, 0.0, 1.0), 0.2), Sphere((0.0, 4.0, 1.0), 0.3), Sphere((9.0, 9.0, 1.0), 0.4)])
    return SceneBatch.from_scenes([a, b])


def test_add_spheres_keeps_scene_and_packs_slots_after_each_scene() -> None:
    batch = _batch()
    out, slots = add_spheres(batch, 2, 0.3)
    assert slots.tolist() == [[1, 2], [3, 4]]
    assert out.sphere_count.tolist() == [3, 5]
    assert torch.equal(out.sphere_center[0, :1], batch.sphere_center[0, :1])
    assert torch.equal(out.sphere_center[1, :3], batch.sphere_center[1, :3])
    assert torch.allclose(out.sphere_radius[0, 1:3], torch.tensor([0.3, 0.3]))
    mask = out.masks()[0]
    assert mask.sum(1).tolist() == [3, 5]


def test_set_spheres_updates_only_selected() -> None:
    out, slots = add_spheres(_batch(), 2, 0.3)
    center = torch.arange(12, dtype=torch.float32).reshape(2, 2, 3)
    where = torch.tensor([[True, False], [False, True]])
    moved = set_spheres(out, slots, center=center, where=where)
    assert torch.equal(moved.sphere_center[0, 1], center[0, 0])
    assert torch.equal(moved.sphere_center[0, 2], out.sphere_center[0, 2])
    assert torch.equal(moved.sphere_center[1, 4], center[1, 1])
    assert torch.equal(moved.sphere_center[1, :3], out.sphere_center[1, :3])


def test_launched_obstacles_hit_the_target() -> None:
    g = torch.Generator().manual_seed(0)
    target = torch.tensor([[0.0, 0.0, 2.0], [5.0, -3.0, 1.5]])
    dirs = random_directions((2, 50), generator=g)
    elevation = torch.rad2deg(torch.asin(dirs[..., 2]))
    assert torch.allclose(torch.linalg.norm(dirs, dim=-1), torch.ones(2, 50))
    assert elevation.min() >= -20.0 - 1e-4 and elevation.max() <= 45.0 + 1e-4
    start, vel = launch_toward(target, dirs, 2.5, 8.0)
    assert torch.allclose(torch.linalg.norm(start - target[:, None], dim=-1), torch.full((2, 50), 8.0))
    assert torch.allclose(torch.linalg.norm(vel, dim=-1), torch.full((2, 50), 2.5))
    arrival = start + vel * (8.0 / 2.5)
    assert torch.allclose(arrival, target[:, None].expand_as(arrival), atol=1e-5)


def test_intercept_course_meets_a_moving_target() -> None:
    target = torch.tensor([[0.0, 0.0, 2.0]])
    target_vel = torch.tensor([[0.5, 0.0, 0.0]])
    dirs = torch.tensor([[[0.0, 1.0, 0.0]]])
    start, vel = launch_toward(target, dirs, 5.0, 10.0, target_velocity=target_vel)
    # closest approach between the obstacle and the moving target is small (first-order intercept)
    t = torch.linspace(0, 4, 4001)
    gap = (start[0, 0] + vel[0, 0] * t[:, None]) - (target[0] + target_vel[0] * t[:, None])
    assert torch.linalg.norm(gap, dim=-1).min() < 0.05
    assert math.isclose(float(torch.linalg.norm(vel)), 5.0, rel_tol=1e-6)
