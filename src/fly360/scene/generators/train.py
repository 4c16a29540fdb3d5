"""``train``: abstract random clutter of the kind the paper's training simulator (the differentiable-physics
lineage) uses - vertical pillars, spheres, yawed boxes and thin horizontal bars at random heights - in
three layouts: ``clutter`` (a mix), ``forest`` (many trunk-like pillars) and ``indoor`` (a walled corridor
hall with a ceiling, floor-to-ceiling pillars and bars). A share of the spheres and boxes moves linearly.

Kept apart from the evaluation worlds on purpose: no compound objects (trees, benches, cars, shelves),
random sizes and materials, a different extent, and a seed stream salted by the env name, so the
benchmark never trains on an evaluation world.
"""

from __future__ import annotations

import math

import numpy as np

from fly360.errors import Fly360Error
from fly360.scene.generators.builder import WorldBuilder, scaled
from fly360.scene.materials import NAMES
from fly360.scene.primitives import Plane, Scene

KINDS = ("clutter", "forest", "indoor")
HALF = 20.0  # outdoor layouts: 40 m x 40 m
_SOLIDS = tuple(n for n in NAMES if n not in ("grass", "dirt", "asphalt", "floor", "ceiling"))
_GROUNDS = ("grass", "dirt", "asphalt", "floor")


def _moving_velocity(rng: np.random.Generator, max_speed: float) -> tuple[float, float, float]:
    """Mostly horizontal linear motion at 0.5..max_speed m/s in a random direction."""
    speed, ang = rng.uniform(0.5, max(max_speed, 0.5)), rng.uniform(0.0, 2.0 * math.pi)
    vz = rng.uniform(-0.2, 0.2) * speed
    return speed * math.cos(ang), speed * math.sin(ang), vz


def _material(rng: np.random.Generator) -> str:
    return str(rng.choice(_SOLIDS))


def _pillars(b: WorldBuilder, n: int, radius: tuple[float, float], height: tuple[float, float]) -> None:
    """Vertical cylinders standing on the ground, radius and height drawn from the given ranges."""
    for _ in range(n):
        x, y = b.rng.uniform(b.bounds[0], b.bounds[1]), b.rng.uniform(b.bounds[2], b.bounds[3])
        b.post(x, y, b.rng.uniform(*radius), b.rng.uniform(*height), _material(b.rng))


def _bars(b: WorldBuilder, n: int, z_max: float) -> None:
    """Thin horizontal bars along x or y at random heights."""
    rng = b.rng
    for _ in range(n):
        x, y = rng.uniform(b.bounds[0], b.bounds[1]), rng.uniform(b.bounds[2], b.bounds[3])
        b.cylinder(
            (x, y, b.ground_z + rng.uniform(0.5, z_max)), rng.uniform(0.04, 0.15), rng.uniform(1.5, 8.0),
            str(rng.choice(["x", "y"])), _material(rng),
        )  # fmt: skip


def _movers(b: WorldBuilder, n_spheres: int, n_boxes: int, z_max: float, moving: float, max_speed: float) -> None:
    """Free-floating spheres and yawed boxes; ``moving`` is the share given a velocity (at least one)."""
    rng = b.rng
    total = n_spheres + n_boxes
    n_moving = min(total, max(1, round(moving * total))) if moving > 0 and total else 0
    movers = set(rng.choice(total, size=n_moving, replace=False).tolist()) if n_moving else set()
    for k in range(total):
        x, y = rng.uniform(b.bounds[0], b.bounds[1]), rng.uniform(b.bounds[2], b.bounds[3])
        z = b.ground_z + rng.uniform(0.3, z_max)
        v = _moving_velocity(rng, max_speed) if k in movers else (0.0, 0.0, 0.0)
        if k < n_spheres:
            b.sphere((x, y, z), rng.uniform(0.3, 1.5), _material(rng), v)
        else:
            half = rng.uniform(0.2, 1.5, size=3)
            b.box((x, y, z), half, _material(rng), rng.uniform(-math.pi, math.pi), v)


def generate(
    rng: np.random.Generator,
    name: str,
    density: float,
    *,
    kind: str | None = None,
    moving: float = 0.3,
    max_speed: float = 3.0,
) -> Scene:
    """``kind`` one of :data:`KINDS` (default: drawn from the seed); ``moving`` the share of free-floating
    obstacles that move (0..1), at up to ``max_speed`` m/s."""
    if kind is None:
        kind = str(rng.choice(KINDS))
    if kind not in KINDS:
        raise Fly360Error(f"train: unknown kind {kind!r} (one of {', '.join(KINDS)})")
    if not (0.0 <= moving <= 1.0) or not (max_speed >= 0.0):
        raise Fly360Error(f"train: need 0 <= moving <= 1 and max_speed >= 0, got {moving}, {max_speed}")
    name = f"{name}-{kind}"
    ground = Plane(0.0, str(rng.choice(_GROUNDS)))
    if kind == "indoor":
        hx, hy, height = (round(float(v), 3) for v in rng.uniform((15.0, 5.0, 3.5), (22.0, 10.0, 6.0)))
        b = WorldBuilder(name, rng, (-hx, hx, -hy, hy), ground, Plane(height, "ceiling"))
        tall = height + 0.1  # walls and pillars reach into the ceiling: no sliver of sky at their tops
        for s in (-1.0, 1.0):
            b.box((0.0, s * (hy - 0.15), tall / 2), (hx, 0.15, tall / 2), _material(rng))
            b.box((s * (hx - 0.15), 0.0, tall / 2), (0.15, hy, tall / 2), _material(rng))
        for _ in range(scaled(4, density)):  # partition walls from a side wall, leaving a gap
            s, length = rng.choice([-1.0, 1.0]), rng.uniform(0.3, 0.7) * 2 * hy
            x = rng.uniform(-hx + 2.0, hx - 2.0)
            b.box((x, s * (hy - length / 2), tall / 2), (0.1, length / 2, tall / 2), _material(rng))
        _pillars(b, scaled(18, density), (0.15, 0.5), (tall, tall))
        _bars(b, scaled(8, density), height - 0.3)
        _movers(b, scaled(8, density), scaled(10, density), height - 0.5, moving, max_speed)
    elif kind == "forest":
        b = WorldBuilder(name, rng, (-HALF, HALF, -HALF, HALF), ground)
        _pillars(b, scaled(70, density), (0.1, 0.5), (6.0, 15.0))
        _bars(b, scaled(4, density), 4.0)
        _movers(b, scaled(10, density), scaled(2, density), 5.0, moving, max_speed)
    else:
        b = WorldBuilder(name, rng, (-HALF, HALF, -HALF, HALF), ground)
        _pillars(b, scaled(20, density), (0.1, 0.8), (4.0, 12.0))
        _bars(b, scaled(12, density), 5.0)
        _movers(b, scaled(15, density), scaled(15, density), 6.0, moving, max_speed)
    return b.scene
