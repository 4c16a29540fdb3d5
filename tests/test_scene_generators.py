"""Procedural worlds: determinism, density, validity, free spawn points, moving obstacles in ``train``."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from fly360.errors import Fly360Error
from fly360.scene import Plane, Scene, SceneBatch
from fly360.scene.distance import signed_distance
from fly360.scene.generators import CLEARANCE, ENVS, EVAL_ENVS, SPAWN_HEIGHTS, find_spawn_points, generate
from fly360.scene.generators.train import KINDS
from fly360.scene.io import scene_from_dict, scene_to_dict

CASES = [(env, seed) for env in ENVS for seed in (0, 1)] + [("train", s) for s in range(2, 8)]


@pytest.mark.parametrize("env", list(ENVS))
def test_deterministic_and_seed_dependent(env: str) -> None:
    a, b, c = generate(env, 5), generate(env, 5), generate(env, 6)
    assert a == b
    assert scene_to_dict(a) != scene_to_dict(c)
    assert a.name == f"{env}-0005" or a.name.startswith(f"{env}-0005-")
    few = generate(env, 5, spawn_count=3)  # spawn points are drawn last: the geometry does not depend on them
    assert len(few.spawn_points) == 3 and scene_to_dict(few) | {"spawn_points": []} == scene_to_dict(a) | {
        "spawn_points": []
    }


@pytest.mark.parametrize("env", list(ENVS))
def test_density_scales_counts(env: str) -> None:
    kw = {"kind": "clutter"} if env == "train" else {}
    n = [generate(env, 1, d, spawn_count=0, **kw).num_primitives for d in (0.5, 1.0, 2.0)]
    assert n[0] < n[1] < n[2], n
    if env == "train":  # free clutter is not rejection-placed, so it scales exactly
        assert n[2] == 2 * n[1]


@pytest.mark.parametrize("env", EVAL_ENVS)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_eval_world_size(env: str, seed: int) -> None:
    s = generate(env, seed, spawn_count=0)
    assert 60 <= s.num_primitives <= 150, s.num_primitives
    assert s.ground is not None


@pytest.mark.parametrize(("env", "seed"), CASES)
def test_worlds_validate_through_the_file_form(env: str, seed: int) -> None:
    s = generate(env, seed)
    assert scene_from_dict(scene_to_dict(s), source=s.name) == s
    x0, x1, y0, y1 = s.bounds
    for p in [*s.spheres, *s.cylinders, *s.boxes]:  # every primitive is centred inside the world
        assert x0 - 1e-6 <= p.center[0] <= x1 + 1e-6 and y0 - 1e-6 <= p.center[1] <= y1 + 1e-6


def _inside_dilated(q: np.ndarray, scene: Scene, delta: float) -> np.ndarray:
    """Independent point-in-solid test for primitives grown by ``delta`` (a superset of the delta-dilation)."""
    hit = np.zeros(len(q), bool)
    for s in scene.spheres:
        hit |= np.linalg.norm(q - s.center, axis=1) < s.radius + delta
    for c in scene.cylinders:
        k = "xyz".index(c.axis)
        rel = q - c.center
        radial = np.linalg.norm(np.delete(rel, k, axis=1), axis=1)
        hit |= (np.abs(rel[:, k]) < c.half_length + delta) & (radial < c.radius + delta)
    for b in scene.boxes:
        rel = q - b.center
        cs, sn = math.cos(b.yaw), math.sin(b.yaw)
        local = np.stack([cs * rel[:, 0] + sn * rel[:, 1], -sn * rel[:, 0] + cs * rel[:, 1], rel[:, 2]], 1)
        hit |= (np.abs(local) < np.array(b.half_extents) + delta).all(1)
    return hit


@pytest.mark.parametrize(("env", "seed"), CASES)
def test_spawn_points_are_free(env: str, seed: int) -> None:
    s = generate(env, seed)
    pts = np.array(s.spawn_points)
    assert len(pts) >= 12, len(pts)
    gz = s.ground.z
    z_top = min(gz + SPAWN_HEIGHTS[1], s.ceiling.z - CLEARANCE if s.ceiling else math.inf)
    assert (pts[:, 2] >= gz + SPAWN_HEIGHTS[0] - 1e-9).all() and (pts[:, 2] <= z_top + 1e-9).all()
    x0, x1, y0, y1 = s.bounds
    assert (pts[:, 0] > x0).all() and (pts[:, 0] < x1).all() and (pts[:, 1] > y0).all() and (pts[:, 1] < y1).all()
    # The closed-form distance (float64 here) keeps the promise ...
    d = signed_distance(torch.from_numpy(pts)[None], SceneBatch.from_scenes([s]))[0]
    assert (d >= CLEARANCE).all(), d.min()
    # ... and so does an independent dense sampling: no grid point of the ball of radius CLEARANCE around
    # a spawn point lies in any primitive grown by delta, i.e. the true clearance exceeds CLEARANCE - delta.
    delta = 0.1
    g = np.arange(-CLEARANCE, CLEARANCE + 1e-9, delta)
    ball = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    ball = ball[np.linalg.norm(ball, axis=1) <= CLEARANCE - delta]
    for p in pts:
        assert not _inside_dilated(p + ball, s, delta).any(), p
    # ... and the spawn points keep their separation.
    gaps = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(len(pts)) * 1e9
    assert gaps.min() >= 2.0 - 1e-9


def test_dense_check_detects_a_blocked_spawn_point() -> None:
    """The independent check above is not vacuous: a sphere 0.5 m away from a point is found."""
    s = generate("park", 0)
    p = np.array(s.spawn_points[0])
    s.spheres.append(type(s.spheres[0])(tuple(p + (0.0, 0.9, 0.0)), 0.4, "grey"))
    g = np.arange(-1.0, 1.0 + 1e-9, 0.1)
    ball = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    assert _inside_dilated(p + ball[np.linalg.norm(ball, axis=1) <= 0.9], s, 0.1).any()


@pytest.mark.parametrize("kind", KINDS)
def test_train_kinds_have_moving_obstacles(kind: str) -> None:
    s = generate("train", 3, kind=kind, max_speed=2.5)
    assert s.name == f"train-0003-{kind}"
    speeds = [np.linalg.norm(p.velocity) for p in [*s.spheres, *s.cylinders, *s.boxes]]
    moving = [v for v in speeds if v > 0]
    assert len(moving) >= 1
    assert max(moving) <= 2.5 * math.sqrt(1 + 0.2**2) + 1e-3 and min(moving) >= 0.5 - 1e-3
    assert (kind == "indoor") == (s.ceiling is not None)
    still = generate("train", 3, kind=kind, moving=0.0)
    assert all(np.linalg.norm(p.velocity) == 0 for p in [*still.spheres, *still.cylinders, *still.boxes])


def test_train_kind_drawn_from_seed_and_forest_is_trunk_dominated() -> None:
    kinds = {generate("train", s, spawn_count=0).name.rsplit("-", 1)[1] for s in range(30)}
    assert kinds == set(KINDS)
    f = generate("train", 0, kind="forest", spawn_count=0)
    assert sum(c.axis == "z" for c in f.cylinders) > 2 * (len(f.spheres) + len(f.boxes))


def test_train_is_not_an_eval_world() -> None:
    """Training clutter uses no compound objects (no trees: a bark trunk under a foliage canopy)."""

    def tree_count(s: Scene) -> int:
        trunks = [c for c in s.cylinders if c.axis == "z" and c.material == "bark"]
        return sum(
            any(sp.material == "foliage" and math.dist(sp.center[:2], c.center[:2]) < 0.1 for sp in s.spheres)
            for c in trunks
        )

    assert tree_count(generate("park", 0)) >= 5 and tree_count(generate("forest", 0)) >= 20
    assert all(tree_count(generate("train", s, spawn_count=0)) == 0 for s in range(5))


def test_factory_is_indoor_and_urban_has_a_street() -> None:
    f = generate("factory", 0)
    assert f.ceiling is not None and f.ceiling.z > SPAWN_HEIGHTS[1] + CLEARANCE
    u = generate("urban", 0)
    assert u.ground.material == "asphalt"
    tall = [b for b in u.boxes if b.center[2] + b.half_extents[2] >= 6.0]
    assert len(tall) >= 8 and all(abs(b.center[1]) > 6.0 for b in tall)  # buildings line the street


def test_bad_arguments() -> None:
    with pytest.raises(Fly360Error, match="unknown env 'moon'"):
        generate("moon", 0)
    with pytest.raises(Fly360Error, match="seed"):
        generate("park", -1)
    for density in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(Fly360Error, match="density"):
            generate("park", 0, density)
    with pytest.raises(Fly360Error, match="takes options"):
        generate("park", 0, kind="forest")
    with pytest.raises(Fly360Error, match="unknown kind"):
        generate("train", 0, kind="desert")
    with pytest.raises(Fly360Error, match="moving"):
        generate("train", 0, moving=1.5)


def test_no_room_gives_no_spawn_points() -> None:
    low = Scene(ground=Plane(0.0), ceiling=Plane(1.5), bounds=(-5.0, 5.0, -5.0, 5.0))
    assert find_spawn_points(low, np.random.default_rng(0)) == []
    open_field = Scene(bounds=(-5.0, 5.0, -5.0, 5.0))
    pts = find_spawn_points(open_field, np.random.default_rng(0), count=5)
    assert len(pts) == 5
