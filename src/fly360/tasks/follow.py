"""Dynamic target following: a target walks a random path through the clutter; keep 5 m behind it, facing it."""

from __future__ import annotations

import numpy as np

from fly360.tasks.layout import Layout
from fly360.tasks.placement import FreeSpace, NoRoom

OFFSET = 5.0  # m of path between the goal and the target
PATH_CLEARANCE = 0.8  # m from the target's path to every obstacle
STEP = 4.0  # m per straight piece of the random walk
CANDIDATES = 24  # headings tried per piece


def layout(space: FreeSpace, rng: np.random.Generator, duration: float, speed: float) -> Layout:
    """A random walk long enough for the whole episode; the goal starts at its beginning."""
    walk = random_walk(space, rng, OFFSET + speed * duration + 2 * STEP)
    return Layout(path=walk, closed=False, goal_speed=speed, subject=None, target_lead=OFFSET, kind="walk")


def random_walk(space: FreeSpace, rng: np.random.Generator, length: float) -> np.ndarray:
    """Vertices of a horizontal polyline of at least ``length`` metres whose pieces keep ``PATH_CLEARANCE``.

    Each piece turns by a random angle (small turns preferred); a dead end turns the walk back the way it came.
    """
    start = space.free_points(rng, 1, max(PATH_CLEARANCE, 1.0), "the follow task's start")[0]
    pts, heading, total = [start], rng.uniform(-np.pi, np.pi), 0.0
    while total < length:
        turns = np.clip(rng.normal(0.0, 0.7, CANDIDATES), -np.pi / 2, np.pi / 2)
        ends = pts[-1] + STEP * np.stack([np.cos(heading + turns), np.sin(heading + turns), 0 * turns], -1)
        ok = np.flatnonzero(space.segment_clear(np.repeat(pts[-1][None], CANDIDATES, 0), ends, PATH_CLEARANCE))
        if len(ok):
            nxt, heading = ends[ok[0]], heading + turns[ok[0]]
        elif len(pts) > 1:
            nxt, heading = pts[-2], heading + np.pi  # dead end: go back
        else:
            raise NoRoom(
                f"scene {space.scene.name!r} has no room for the follow task: no {STEP:g} m straight path keeping "
                f"{PATH_CLEARANCE:g} m from obstacles leaves the start {np.round(start, 2).tolist()}"
            )
        pts.append(nxt)
        total += STEP
    return np.array(pts)
