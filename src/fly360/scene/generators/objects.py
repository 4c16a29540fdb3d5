"""Compound objects shared by several worlds, each a few primitives standing on the ground."""

from __future__ import annotations

import math

from fly360.scene.generators.builder import WorldBuilder, offset


def tree(
    b: WorldBuilder,
    x: float,
    y: float,
    *,
    trunk_height: float,
    trunk_radius: float,
    canopy_radius: float,
    canopies: int = 1,
) -> None:
    """Bark trunk up to ``trunk_height`` with ``canopies`` foliage spheres clustered around its top."""
    rng = b.rng
    b.post(x, y, trunk_radius, trunk_height, "bark")
    top = b.ground_z + trunk_height
    for k in range(canopies):
        r = canopy_radius * (1.0 if k == 0 else rng.uniform(0.6, 0.85))
        if k == 0:
            cx, cy, cz = x, y, top + 0.4 * r
        else:
            ang, dist = rng.uniform(0, 2 * math.pi), rng.uniform(0.4, 0.8) * canopy_radius
            cx, cy, cz = x + dist * math.cos(ang), y + dist * math.sin(ang), top + rng.uniform(-0.2, 0.6) * r
        b.sphere((cx, cy, cz), r, "foliage")


def lamp_post(b: WorldBuilder, x: float, y: float, *, height: float = 4.0, arm: float = 0.0, yaw: float = 0.0) -> None:
    """Thin metal post with a lamp sphere on top; with ``arm`` > 0 the lamp hangs out on a horizontal arm
    pointing along ``yaw`` (only axis-aligned arms: ``yaw`` is rounded to a multiple of 90 degrees)."""
    b.post(x, y, 0.07, height, "metal")
    top = b.ground_z + height
    if arm <= 0.0:
        b.sphere((x, y, top + 0.2), 0.25, "glass")
        return
    quarter = round(yaw / (math.pi / 2)) % 4
    ex, ey = offset(x, y, quarter * math.pi / 2, arm, 0.0)
    axis = "x" if quarter % 2 == 0 else "y"
    b.cylinder(((x + ex) / 2, (y + ey) / 2, top - 0.05), 0.05, arm / 2, axis, "metal")
    b.sphere((ex, ey, top - 0.3), 0.22, "glass")


def bush(b: WorldBuilder, x: float, y: float, radius: float) -> None:
    """A foliage sphere half sunk into the ground."""
    b.sphere((x, y, b.ground_z + 0.45 * radius), radius, "foliage")
