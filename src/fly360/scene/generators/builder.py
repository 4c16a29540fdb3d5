"""Shared helpers for the procedural worlds: a scene builder with footprint-aware placement and spawn points.

A world module draws every random number from one ``numpy.random.Generator`` in a fixed order, so a
seed fully determines the scene. Placement works on 2-D footprint discs (``reserve``/``free_spot``): a
tree and a bench never share ground. Spawn points are checked with the closed-form scene distance
(:func:`fly360.scene.distance.signed_distance`, ground and ceiling included).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

from fly360.scene.distance import signed_distance
from fly360.scene.primitives import Box, Cylinder, Plane, Scene, SceneBatch, Sphere

CLEARANCE = 1.0  # promised minimum distance (m) from a spawn point to every primitive, ground and ceiling
SPAWN_HEIGHTS = (1.0, 3.0)  # flight heights (m above ground) at which spawn points are drawn
SPAWN_SEPARATION = 2.0  # minimum distance (m) between two spawn points
SPAWN_COUNT = 24
_SLACK = 0.01  # spawn points must beat CLEARANCE by this much (rounding to mm, float32 geometry)

Vec = Sequence[float]


def _r(x: float) -> float:
    """Geometry is rounded to the millimetre: short, exact-looking files."""
    return round(float(x), 3)


def _v(v: Vec) -> tuple[float, float, float]:
    return _r(v[0]), _r(v[1]), _r(v[2])


def scaled(base: float, density: float) -> int:
    """Number of objects of a kind at ``density`` (``base`` at density 1)."""
    return int(round(base * density))


def offset(x: float, y: float, yaw: float, dx: float, dy: float) -> tuple[float, float]:
    """World position of the local offset ``(dx, dy)`` of an object at ``(x, y)`` turned by ``yaw``."""
    c, s = math.cos(yaw), math.sin(yaw)
    return x + c * dx - s * dy, y + s * dx + c * dy


class WorldBuilder:
    """Accumulates the primitives of one world in ``scene``."""

    def __init__(
        self,
        name: str,
        rng: np.random.Generator,
        bounds: tuple[float, float, float, float],
        ground: Plane | None,
        ceiling: Plane | None = None,
    ) -> None:
        self.rng = rng
        ground, ceiling = (None if p is None else Plane(_r(p.z), p.material) for p in (ground, ceiling))
        self.scene = Scene(name=name, ground=ground, ceiling=ceiling, bounds=tuple(_r(b) for b in bounds))
        self._discs: list[tuple[float, float, float]] = []

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        assert self.scene.bounds is not None
        return self.scene.bounds

    @property
    def ground_z(self) -> float:
        return self.scene.ground.z if self.scene.ground is not None else 0.0

    # primitives -----------------------------------------------------------------------------------------
    def sphere(self, center: Vec, radius: float, material: str, velocity: Vec = (0.0, 0.0, 0.0)) -> None:
        self.scene.spheres.append(Sphere(_v(center), _r(radius), material, _v(velocity)))

    def cylinder(
        self, center: Vec, radius: float, half_length: float, axis: str, material: str, velocity: Vec = (0, 0, 0)
    ) -> None:
        self.scene.cylinders.append(Cylinder(_v(center), _r(radius), _r(half_length), axis, material, _v(velocity)))

    def post(self, x: float, y: float, radius: float, height: float, material: str, base: float | None = None) -> None:
        """Vertical cylinder standing on the ground (or on ``base``) up to ``height`` above it."""
        z0 = self.ground_z if base is None else base
        self.cylinder((x, y, z0 + height / 2), radius, height / 2, "z", material)

    def box(
        self, center: Vec, half_extents: Vec, material: str, yaw: float = 0.0, velocity: Vec = (0.0, 0.0, 0.0)
    ) -> None:
        yaw = math.remainder(float(yaw), 2 * math.pi)
        self.scene.boxes.append(Box(_v(center), _v(half_extents), _r(yaw), material, _v(velocity)))

    # placement ------------------------------------------------------------------------------------------
    def reserve(self, x: float, y: float, radius: float) -> None:
        """Mark a footprint disc as occupied."""
        self._discs.append((float(x), float(y), float(radius)))

    def reserve_segment(self, x0: float, y0: float, x1: float, y1: float, half_width: float) -> None:
        """Occupy a thin strip (a wall, a shelf, a log) with a chain of discs."""
        n = max(2, int(math.hypot(x1 - x0, y1 - y0) / max(half_width, 0.25)) + 1)
        for t in np.linspace(0.0, 1.0, n):
            self.reserve(x0 + t * (x1 - x0), y0 + t * (y1 - y0), half_width)

    def is_free(self, x: float, y: float, radius: float, gap: float = 0.0) -> bool:
        return all(math.hypot(x - dx, y - dy) >= radius + dr + gap for dx, dy, dr in self._discs)

    def free_spot(
        self,
        radius: float,
        *,
        gap: float = 0.0,
        region: tuple[float, float, float, float] | None = None,
        tries: int = 200,
        reserve: bool = True,
    ) -> tuple[float, float] | None:
        """A uniformly drawn centre ``(x, y)`` inside ``region`` (default: the bounds shrunk by ``radius``)
        whose footprint disc keeps ``gap`` from every reserved disc; ``None`` when ``tries`` draws all fail."""
        if region is None:
            x0, x1, y0, y1 = self.bounds
            region = (x0 + radius, x1 - radius, y0 + radius, y1 - radius)
        lo, hi = np.array([region[0], region[2]]), np.array([region[1], region[3]])
        for _ in range(tries):
            x, y = self.rng.uniform(lo, hi)
            if self.is_free(x, y, radius, gap):
                if reserve:
                    self.reserve(x, y, radius)
                return float(x), float(y)
        return None


def find_spawn_points(
    scene: Scene,
    rng: np.random.Generator,
    *,
    count: int = SPAWN_COUNT,
    candidates: int | None = None,
    clearance: float = CLEARANCE,
    heights: tuple[float, float] = SPAWN_HEIGHTS,
    separation: float = SPAWN_SEPARATION,
) -> list[tuple[float, float, float]]:
    """Free start points: random candidates at flight height inside the bounds (shrunk by ``clearance``),
    kept where the distance to every primitive, the ground and the ceiling is at least ``clearance``,
    then thinned greedily so that no two are closer than ``separation``. ``candidates`` defaults to
    ``48 * count`` (at least 256): plenty for the worlds here, where a good share of the volume is free."""
    if count <= 0:
        return []
    candidates = candidates if candidates is not None else max(256, 48 * count)
    x0, x1, y0, y1 = scene.bounds if scene.bounds is not None else (-20.0, 20.0, -20.0, 20.0)
    gz = scene.ground.z if scene.ground is not None else 0.0
    z_hi = gz + heights[1]
    if scene.ceiling is not None:
        z_hi = min(z_hi, scene.ceiling.z - clearance)
    z_lo = gz + heights[0]
    if z_hi < z_lo:
        return []
    lo = np.array([x0 + clearance, y0 + clearance, z_lo])
    hi = np.array([x1 - clearance, y1 - clearance, z_hi])
    pts = np.round(rng.uniform(lo, hi, size=(candidates, 3)), 3)
    batch = SceneBatch.from_scenes([scene])
    chosen: list[np.ndarray] = []
    chunk = max(64, 8 * count)  # the distance check dominates: evaluate lazily, stop once enough are found
    for start in range(0, candidates, chunk):
        part = pts[start : start + chunk]
        with torch.no_grad():
            d = signed_distance(torch.from_numpy(part).float()[None], batch)[0].numpy()
        for p in part[d >= clearance + _SLACK]:
            if not chosen or np.linalg.norm(np.asarray(chosen) - p, axis=1).min() >= separation:
                chosen.append(p)
                if len(chosen) == count:
                    break
        if len(chosen) >= count:
            break
    return [(float(p[0]), float(p[1]), float(p[2])) for p in chosen]
