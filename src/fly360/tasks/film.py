"""Fixed-trajectory filming: fly a closed path (an orbit, else a spline loop) around a subject, facing it."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from fly360.tasks.layout import Layout
from fly360.tasks.paths import catmull_rom_loop, circle
from fly360.tasks.placement import FreeSpace, NoRoom

if TYPE_CHECKING:
    from fly360.tasks.spec import TaskSpec

PATH_SPEED = 1.5  # m/s along the filming path
PATH_CLEARANCE = 0.8  # m from the path to every obstacle
ORBIT_RADII = (6.0, 5.0, 7.0, 4.0, 8.0)  # m, tried in this order
SPLINE_RADII = np.linspace(9.0, 2.5, 14)  # m, per control point: the widest free one
SPLINE_POINTS = 12
SUBJECT_TRIES = 32
FLIGHT_HEIGHT = 2.0  # m above ground
SUBJECT_HEIGHT = 1.0  # m above ground


def layout(space: FreeSpace, rng: np.random.Generator, spec: TaskSpec | None = None) -> Layout:
    """An orbit around a subject when one fits in free space, else a spline loop; subjects are tried in turn."""
    z = float(np.clip(space.ground + FLIGHT_HEIGHT, *space.z_range))
    subjects = space.free_points(rng, SUBJECT_TRIES, 0.5, "the film subject", minimum=1)
    for centre in subjects:
        subject = np.array([centre[0], centre[1], space.ground + SUBJECT_HEIGHT])
        phase = rng.uniform(0, 2 * np.pi)
        for radius in ORBIT_RADII:
            loop = circle(subject, radius, z, phase=phase)
            if _loop_clear(space, loop):
                return Layout(loop, closed=True, goal_speed=PATH_SPEED, subject=subject, kind="orbit")
        loop = _spline(space, subject, z, phase)
        if loop is not None:
            return Layout(loop, closed=True, goal_speed=PATH_SPEED, subject=subject, kind="spline")
    raise NoRoom(
        f"scene {space.scene.name!r} has no room for the film task: no closed path 2.5-9 m around a subject at "
        f"{z - space.ground:g} m height keeps {PATH_CLEARANCE:g} m from every obstacle (tried {len(subjects)} subjects)"
    )


def _loop_clear(space: FreeSpace, loop: np.ndarray) -> bool:
    return bool(space.segment_clear(loop, np.roll(loop, -1, 0), PATH_CLEARANCE).all())


def _spline(space: FreeSpace, subject: np.ndarray, z: float, phase: float) -> np.ndarray | None:
    """Closed Catmull-Rom loop through one free point per angle, each as close to a common radius as the
    clutter allows (several common radii tried), or None when no such loop keeps its clearance."""
    angles = phase + 2 * np.pi * np.arange(SPLINE_POINTS) / SPLINE_POINTS
    dirs = np.stack([np.cos(angles), np.sin(angles)], -1)
    xy = subject[None, None, :2] + SPLINE_RADII[None, :, None] * dirs[:, None, :]
    pts = np.concatenate([xy, np.full((*xy.shape[:2], 1), z)], -1)  # (angles, radii, 3)
    free = (space.distance(pts.reshape(-1, 3)) >= PATH_CLEARANCE + 0.3).reshape(SPLINE_POINTS, -1)
    free &= space.inside(pts.reshape(-1, 3), PATH_CLEARANCE).reshape(SPLINE_POINTS, -1)
    if not free.any(1).all():
        return None
    for base in ORBIT_RADII:
        cost = np.where(free, np.abs(SPLINE_RADII[None, :] - base), np.inf)
        loop = catmull_rom_loop(pts[np.arange(SPLINE_POINTS), cost.argmin(1)])
        if _loop_clear(space, loop):
            return loop
    return None
