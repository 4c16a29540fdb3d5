"""``factory``: an indoor hall (walls, ceiling) with a grid of pillars, roof beams, machinery, shelving
racks, overhead pipes with risers, and crates."""

from __future__ import annotations

import math

import numpy as np

from fly360.scene.generators.builder import WorldBuilder, offset, scaled
from fly360.scene.primitives import Plane, Scene

HX, HY, HEIGHT = 20.0, 14.0, 8.0  # hall: x in [-20, 20], y in [-14, 14], ceiling at 8 m
BOUNDS = (-HX, HX, -HY, HY)
PILLAR_X, PILLAR_Y = (-15.0, -5.0, 5.0, 15.0), (-7.0, 7.0)
WALL = 0.2  # half thickness


def machine(b: WorldBuilder, gap: float) -> bool:
    """Painted base block with a tank or housing on top and a control cabinet at one end, placed in a free
    spot (``False`` when none is found)."""
    rng, z = b.rng, b.ground_z
    hx, hy, hz = rng.uniform(0.8, 2.0), rng.uniform(0.6, 1.4), rng.uniform(0.4, 0.8)
    yaw = rng.choice([0.0, math.pi / 2]) + rng.normal(0.0, 0.1)
    spot = b.free_spot(math.hypot(hx + 0.6, hy), gap=gap)
    if spot is None:
        return False
    x, y = spot
    b.box((x, y, z + hz), (hx, hy, hz), str(rng.choice(["paint-yellow", "paint-blue", "metal"])), yaw)
    if rng.random() < 0.5:
        b.cylinder((x, y, z + 2 * hz + 0.6), min(hx, hy) * 0.7, 0.6, "z", "metal")
    else:
        b.box((x, y, z + 2 * hz + 0.4), (hx * 0.6, hy * 0.6, 0.4), "metal", yaw)
    px, py = offset(x, y, yaw, hx + 0.3, 0.0)
    b.box((px, py, z + 0.9), (0.25, 0.4, 0.9), "paint-blue", yaw)
    return True


def shelf(b: WorldBuilder, x: float, y: float, along_x: bool, length: float) -> None:
    """Rack of ``length`` m: two end frames and four boards up to 4 m."""
    hl, hd = length / 2, 0.55
    half = (hl, hd, 0.03) if along_x else (hd, hl, 0.03)
    for k in range(4):
        b.box((x, y, b.ground_z + 0.15 + k * 1.25), half, "wood")
    for end in (-hl, hl):
        ex, ey = (x + end, y) if along_x else (x, y + end)
        b.box((ex, ey, b.ground_z + 2.0), (0.04, hd, 2.0) if along_x else (hd, 0.04, 2.0), "metal")
    if along_x:
        b.reserve_segment(x - hl, y, x + hl, y, hd + 0.4)
    else:
        b.reserve_segment(x, y - hl, x, y + hl, hd + 0.4)


def generate(rng: np.random.Generator, name: str, density: float) -> Scene:
    b = WorldBuilder(name, rng, BOUNDS, Plane(0.0, "floor"), Plane(HEIGHT, "ceiling"))
    z = b.ground_z
    for sx in (-1.0, 1.0):  # walls, inside the bounds
        b.box((sx * (HX - WALL), 0.0, z + HEIGHT / 2), (WALL, HY, HEIGHT / 2), "concrete")
        b.box((0.0, sx * (HY - WALL), z + HEIGHT / 2), (HX - 2 * WALL, WALL, HEIGHT / 2), "brick")
        b.reserve_segment(sx * HX, -HY, sx * HX, HY, 0.6)
        b.reserve_segment(-HX, sx * HY, HX, sx * HY, 0.6)
    for px in PILLAR_X:
        for py in PILLAR_Y:
            b.box((px, py, z + HEIGHT / 2), (0.3, 0.3, HEIGHT / 2), "concrete")
            b.reserve(px, py, 0.5)
    beam_z = z + HEIGHT - 0.9
    for py in PILLAR_Y:  # roof beams along x over each pillar row, cross beams along y over each column
        b.box((0.0, py, beam_z), (HX - 2 * WALL, 0.15, 0.3), "metal")
    for px in PILLAR_X:
        b.box((px, 0.0, beam_z - 0.6), (0.15, HY - 2 * WALL, 0.3), "metal")
    for _ in range(scaled(5, density)):  # overhead pipes with a riser to the floor
        along_x, r, pz = rng.random() < 0.5, rng.uniform(0.1, 0.3), z + rng.uniform(3.5, 6.0)
        half = rng.uniform(6.0, HX - 3.0 if along_x else HY - 3.0)
        c = rng.uniform(-(HY if along_x else HX) + 3.0, (HY if along_x else HX) - 3.0)
        centre = (0.0, c, pz) if along_x else (c, 0.0, pz)
        b.cylinder(centre, r, half, "x" if along_x else "y", str(rng.choice(["metal", "rust"])))
        end = half * (1 if rng.random() < 0.5 else -1)
        rx, ry = (end, c) if along_x else (c, end)
        if b.is_free(rx, ry, r + 0.2):
            b.post(rx, ry, r, pz - z, "rust")
            b.reserve(rx, ry, r + 0.5)
    for _ in range(scaled(4, density)):
        along_x, length = rng.random() < 0.5, rng.uniform(5.0, 9.0)
        spot = b.free_spot(length / 2 + 0.6, gap=1.0, reserve=False)
        if spot is not None:
            shelf(b, *spot, along_x, length)
    for _ in range(scaled(6, density)):
        machine(b, gap=1.0)
    for _ in range(scaled(8, density)):  # crates, sometimes stacked
        h = rng.uniform(0.3, 0.6)
        spot = b.free_spot(h * 1.5, gap=0.6)
        if spot is not None:
            yaw = rng.uniform(-math.pi, math.pi)
            b.box((*spot, z + h), (h, h, h), "wood", yaw)
            if rng.random() < 0.4:
                b.box((*spot, z + 2 * h + 0.5 * h), (0.7 * h, 0.7 * h, 0.5 * h), "wood", yaw + rng.uniform(-0.4, 0.4))
    return b.scene
