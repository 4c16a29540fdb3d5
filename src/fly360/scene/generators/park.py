"""``park``: open grass with sparse trees (trunk + canopies), benches, lamp posts, bushes, bins and a brick wall."""

from __future__ import annotations

import math

import numpy as np

from fly360.scene.generators.builder import WorldBuilder, offset, scaled
from fly360.scene.generators.objects import bush, lamp_post, tree
from fly360.scene.primitives import Plane, Scene

BOUNDS = (-25.0, 25.0, -25.0, 25.0)


def bench(b: WorldBuilder, x: float, y: float, yaw: float) -> None:
    """Wooden seat and backrest on two concrete side supports, 1.8 m long, facing local -y."""
    z = b.ground_z
    b.box((x, y, z + 0.45), (0.9, 0.22, 0.03), "wood", yaw)
    bx, by = offset(x, y, yaw, 0.0, 0.2)
    b.box((bx, by, z + 0.75), (0.9, 0.03, 0.2), "wood", yaw)
    for side in (-0.8, 0.8):
        lx, ly = offset(x, y, yaw, side, 0.0)
        b.box((lx, ly, z + 0.21), (0.04, 0.22, 0.21), "concrete", yaw)


def generate(rng: np.random.Generator, name: str, density: float) -> Scene:
    b = WorldBuilder(name, rng, BOUNDS, Plane(0.0, "grass"))
    # One brick wall along an edge of the park.
    length, height = rng.uniform(10.0, 18.0), rng.uniform(1.8, 3.0)
    wx, wy = rng.uniform(-8.0, 8.0), rng.choice([-1.0, 1.0]) * rng.uniform(16.0, 20.0)
    b.box((wx, wy, height / 2), (length / 2, 0.2, height / 2), "brick")
    b.reserve_segment(wx - length / 2, wy, wx + length / 2, wy, 0.8)
    for _ in range(scaled(14, density)):
        trunk_r = rng.uniform(0.15, 0.35)
        canopy = rng.uniform(1.5, 2.6)
        spot = b.free_spot(canopy * 0.8, gap=4.0)
        if spot is not None:
            trunk = max(rng.uniform(2.5, 4.0), 0.6 * canopy + 2.0)  # canopy bottom >= ~2 m
            tree(
                b,
                *spot,
                trunk_height=trunk,
                trunk_radius=trunk_r,
                canopy_radius=canopy,
                canopies=int(rng.integers(1, 4)),
            )
    for _ in range(scaled(6, density)):
        spot = b.free_spot(1.2, gap=1.5)
        if spot is not None:
            bench(b, *spot, rng.uniform(-math.pi, math.pi))
    for _ in range(scaled(8, density)):
        spot = b.free_spot(0.5, gap=4.0)
        if spot is not None:
            lamp_post(b, *spot, height=rng.uniform(3.5, 4.5))
    for _ in range(scaled(10, density)):
        r = rng.uniform(0.4, 0.9)
        spot = b.free_spot(r, gap=1.0)
        if spot is not None:
            bush(b, *spot, r)
    for _ in range(scaled(4, density)):
        spot = b.free_spot(0.4, gap=1.0)
        if spot is not None:
            b.post(*spot, 0.3, 0.9, "plastic")
    return b.scene
