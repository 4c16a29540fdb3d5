"""``urban``: a street along x between two rows of building blocks, with sidewalks, lamp posts overhanging
the road, parked cars, street trees, sign posts and a few cables strung across the street."""

from __future__ import annotations

import math

import numpy as np

from fly360.scene.generators.builder import WorldBuilder, offset, scaled
from fly360.scene.generators.objects import lamp_post, tree
from fly360.scene.primitives import Plane, Scene

HALF_LENGTH = 40.0  # street runs x in [-40, 40]
ROAD = 6.0  # road |y| < 6
WALK = 9.0  # sidewalk 6 < |y| < 9, buildings beyond
BOUNDS = (-HALF_LENGTH, HALF_LENGTH, -20.0, 20.0)
FACADES = ("brick", "concrete", "glass", "stone")
PAINTS = ("paint-red", "paint-blue", "paint-yellow", "metal", "plastic", "grey")


def car(b: WorldBuilder, x: float, y: float, yaw: float, paint: str) -> None:
    """Body and cabin, 4.4 m x 1.8 m x 1.5 m."""
    z = b.ground_z
    b.box((x, y, z + 0.65), (2.2, 0.9, 0.4), paint, yaw)
    cx, cy = offset(x, y, yaw, -0.2, 0.0)
    b.box((cx, cy, z + 1.3), (1.2, 0.8, 0.25), "glass", yaw)


def sign(b: WorldBuilder, x: float, y: float, yaw: float, paint: str) -> None:
    """Thin pole with a plate facing along ``yaw``."""
    b.post(x, y, 0.04, 2.6, "metal")
    b.box((x, y, b.ground_z + 2.3), (0.03, 0.35, 0.3), paint, yaw)


def generate(rng: np.random.Generator, name: str, density: float) -> Scene:
    b = WorldBuilder(name, rng, BOUNDS, Plane(0.0, "asphalt"))
    z = b.ground_z
    for side in (-1.0, 1.0):
        b.box((0.0, side * (ROAD + WALK) / 2, z + 0.075), (HALF_LENGTH, (WALK - ROAD) / 2, 0.075), "concrete")
        # Building blocks: widths and alley gaps drawn until the street is lined.
        x = -HALF_LENGTH + rng.uniform(0.0, 3.0)
        while x < HALF_LENGTH - 6.0:
            width = min(rng.uniform(8.0, 16.0), HALF_LENGTH - x)
            depth, height = rng.uniform(7.0, 10.5), rng.uniform(6.0, 30.0)
            y = side * (WALK + 0.5 + depth / 2)
            b.box((x + width / 2, y, z + height / 2), (width / 2, depth / 2, height / 2), str(rng.choice(FACADES)))
            x += width + rng.choice([0.0, rng.uniform(2.0, 4.0)])
    sidewalk = {s: (-HALF_LENGTH, HALF_LENGTH, *sorted((s * (ROAD + 0.3), s * (WALK - 0.3)))) for s in (-1.0, 1.0)}
    for k in range(scaled(10, density)):  # lamp posts on the curb, arms over the road
        side = 1.0 if k % 2 else -1.0
        spot = b.free_spot(0.3, gap=7.0, region=(-HALF_LENGTH, HALF_LENGTH, *sorted((side * 6.2, side * 6.6))))
        if spot is not None:
            lamp_post(b, *spot, height=rng.uniform(5.5, 6.5), arm=1.6, yaw=-side * math.pi / 2)
    for k in range(scaled(12, density)):  # street trees
        side = 1.0 if k % 2 else -1.0
        spot = b.free_spot(0.8, gap=3.0, region=sidewalk[side])
        if spot is not None:
            tree(b, *spot, trunk_height=rng.uniform(2.8, 3.8), trunk_radius=0.15, canopy_radius=rng.uniform(1.2, 1.8))
    for k in range(scaled(6, density)):
        side = 1.0 if k % 2 else -1.0
        spot = b.free_spot(0.4, gap=1.0, region=sidewalk[side])
        if spot is not None:
            sign(b, *spot, rng.uniform(-math.pi, math.pi), str(rng.choice(["paint-red", "paint-blue"])))
    for k in range(scaled(12, density)):  # parked cars in the curb lanes
        side = 1.0 if k % 2 else -1.0
        lane = (-HALF_LENGTH, HALF_LENGTH, *sorted((side * 4.3, side * 5.2)))
        spot = b.free_spot(2.3, gap=0.8, region=lane)
        if spot is not None:
            car(b, *spot, rng.normal(0.0, 0.04) + (math.pi if rng.random() < 0.5 else 0.0), str(rng.choice(PAINTS)))
    for _ in range(scaled(6, density)):  # bollards and bins on the sidewalks
        spot = b.free_spot(0.3, gap=0.5, region=sidewalk[float(rng.choice([-1.0, 1.0]))])
        if spot is not None:
            b.post(*spot, 0.25, 1.0, str(rng.choice(["plastic", "metal"])))
    for _ in range(scaled(3, density)):  # cables across the street at 5-7 m
        b.cylinder(
            (rng.uniform(-HALF_LENGTH + 5, HALF_LENGTH - 5), 0.0, rng.uniform(5.0, 7.0)), 0.04, WALK, "y", "metal"
        )
    return b.scene
