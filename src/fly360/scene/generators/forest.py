"""``forest``: dense tall trunks with high canopies, saplings, bushes, rocks and fallen logs along x or y."""

from __future__ import annotations

import numpy as np

from fly360.scene.generators.builder import WorldBuilder, scaled
from fly360.scene.generators.objects import bush, tree
from fly360.scene.primitives import Plane, Scene

BOUNDS = (-18.0, 18.0, -18.0, 18.0)


def generate(rng: np.random.Generator, name: str, density: float) -> Scene:
    b = WorldBuilder(name, rng, BOUNDS, Plane(0.0, "dirt"))
    for _ in range(scaled(6, density)):  # fallen logs first: they need long free strips
        axis = str(rng.choice(["x", "y"]))
        r, half = rng.uniform(0.2, 0.4), rng.uniform(2.0, 4.0)
        spot = b.free_spot(half, gap=0.5, reserve=False)
        if spot is None:
            continue
        x, y = spot
        dx, dy = (half, 0.0) if axis == "x" else (0.0, half)
        b.cylinder((x, y, b.ground_z + r), r, half, axis, "bark")
        b.reserve_segment(x - dx, y - dy, x + dx, y + dy, r + 0.3)
    for _ in range(scaled(36, density)):  # mature trees: trunks through flight height, canopies above ~4 m
        trunk_r = rng.uniform(0.15, 0.45)
        spot = b.free_spot(trunk_r + 0.6, gap=1.2)
        if spot is not None:
            tree(
                b, *spot, trunk_height=rng.uniform(5.0, 9.0), trunk_radius=trunk_r,
                canopy_radius=rng.uniform(1.6, 3.0), canopies=int(rng.integers(1, 3)),
            )  # fmt: skip
    for _ in range(scaled(6, density)):  # saplings: canopies at flight height
        spot = b.free_spot(0.9, gap=0.8)
        if spot is not None:
            tree(b, *spot, trunk_height=rng.uniform(1.4, 2.2), trunk_radius=0.06, canopy_radius=rng.uniform(0.6, 1.0))
    for _ in range(scaled(15, density)):
        r = rng.uniform(0.4, 1.1)
        spot = b.free_spot(r, gap=0.3)
        if spot is not None:
            bush(b, *spot, r)
    for _ in range(scaled(5, density)):
        r = rng.uniform(0.3, 0.8)
        spot = b.free_spot(r, gap=0.3)
        if spot is not None:
            b.sphere((*spot, b.ground_z + 0.2 * r), r, "stone")
    return b.scene
