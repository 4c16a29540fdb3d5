"""Free-space queries on one scene: where a task may put its hover point, subject, paths and spawn.

Everything works on any :class:`~fly360.scene.primitives.Scene` (a procedural world or a user's file), using
the closed-form scene distance. When there is no room, :class:`NoRoom` (a :class:`Fly360Error`) says what
the task needed.
"""

from __future__ import annotations

import numpy as np
import torch

from fly360.errors import Fly360Error
from fly360.scene.distance import signed_distance
from fly360.scene.primitives import Scene, SceneBatch

HEIGHTS = (1.0, 3.0)  # flight band above the ground (m)


class NoRoom(Fly360Error):
    """The scene has no free space of the kind a task needs."""


class FreeSpace:
    """Distance queries and random free points of one static scene."""

    def __init__(self, scene: Scene, heights: tuple[float, float] = HEIGHTS) -> None:
        self.scene = scene
        self.batch = SceneBatch.from_scenes([scene])
        self.ground = scene.ground.z if scene.ground is not None else 0.0
        lo, hi = self.ground + heights[0], self.ground + heights[1]
        if scene.ceiling is not None:
            hi = min(hi, scene.ceiling.z - 0.5)
        self.z_range = (lo, hi)
        if scene.bounds is not None:
            self.bounds = tuple(float(b) for b in scene.bounds)
        else:
            centres = [p.center for p in (*scene.spheres, *scene.cylinders, *scene.boxes)]
            c = np.array(centres, np.float64).reshape(-1, 3) if centres else np.zeros((1, 3))
            self.bounds = (c[:, 0].min() - 5.0, c[:, 0].max() + 5.0, c[:, 1].min() - 5.0, c[:, 1].max() + 5.0)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance ``(N,)`` of ``(N, 3)`` points to every obstacle, ground and ceiling included."""
        pts = torch.as_tensor(np.asarray(points, np.float64).reshape(-1, 3), dtype=torch.float32)
        with torch.no_grad():
            d = signed_distance(pts[None], self.batch)[0].double().numpy()
        return np.where(np.isfinite(d), d, 1e9)

    def inside(self, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Whether ``(N, 3)`` points lie within the bounds shrunk by ``margin`` and the flight band."""
        p = np.asarray(points).reshape(-1, 3)
        x0, x1, y0, y1 = self.bounds
        z0, z1 = self.z_range
        return (
            (p[:, 0] >= x0 + margin) & (p[:, 0] <= x1 - margin) & (p[:, 1] >= y0 + margin) & (p[:, 1] <= y1 - margin)
            & (p[:, 2] >= z0 - 1e-9) & (p[:, 2] <= z1 + 1e-9)
        )  # fmt: skip

    def segment_clear(self, a: np.ndarray, b: np.ndarray, clearance: float, spacing: float = 0.25) -> np.ndarray:
        """For ``(N, 3)`` segment ends ``a``, ``b``: whether every point along them keeps ``clearance``."""
        a, b = np.asarray(a, np.float64).reshape(-1, 3), np.asarray(b, np.float64).reshape(-1, 3)
        n = max(2, int(np.ceil(np.linalg.norm(b - a, axis=-1).max() / spacing)) + 1)
        s = np.linspace(0.0, 1.0, n)
        pts = a[:, None] + s[None, :, None] * (b - a)[:, None]
        ok = self.distance(pts.reshape(-1, 3)).reshape(len(a), n) >= clearance
        return ok.all(1) & self.inside(pts.reshape(-1, 3), clearance).reshape(len(a), n).all(1)

    def free_points(
        self, rng: np.random.Generator, count: int, clearance: float, what: str, *, minimum: int | None = None,
        candidates: int = 4096,
    ) -> np.ndarray:  # fmt: skip
        """Up to ``count`` random points ``(n, 3)`` in the flight band keeping ``clearance`` from everything.

        Tries the scene's own spawn points first, then uniform candidates; raises :class:`NoRoom` when fewer
        than ``minimum`` (default ``count``) exist.
        """
        minimum = count if minimum is None else minimum
        found = []
        if self.scene.spawn_points:
            sp = np.array(self.scene.spawn_points, np.float64)
            sp = sp[(self.distance(sp) >= clearance) & self.inside(sp, clearance)]
            found.extend(sp[rng.permutation(len(sp))])
        if len(found) < count:
            x0, x1, y0, y1 = self.bounds
            z0, z1 = self.z_range
            if z1 >= z0:
                lo = np.array([x0 + clearance, y0 + clearance, z0])
                hi = np.array([x1 - clearance, y1 - clearance, z1])
                cand = rng.uniform(lo, np.maximum(hi, lo), size=(candidates, 3))
                found.extend(cand[self.distance(cand) >= clearance])
        if len(found) < minimum:
            raise NoRoom(
                f"scene {self.scene.name!r} has no room for {what}: need {minimum} point(s) at least {clearance:g} m "
                f"from every obstacle, {HEIGHTS[0]:g}-{HEIGHTS[1]:g} m above the ground, inside the bounds "
                f"{tuple(round(b, 2) for b in self.bounds)}"
            )
        return np.array(found[:count])
