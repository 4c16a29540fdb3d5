"""Dynamic target following: a target walks a random path through the clutter; keep 5 m behind it, facing it."""

from __future__ import annotations

import numpy as np

from fly360.tasks.layout import Layout
from fly360.tasks.placement import FreeSpace, NoRoom

OFFSET = 5.0  # m of path between the goal and the target
PATH_CLEARANCE = 0.8  # m from the target's path to every obstacle
STEP = 4.0  # m per straight piece of the random walk
CANDIDATES = 24  # headings tried per piece
START_TRIES = 16  # other start points tried when the walk cannot leave the first one


def layout(space: FreeSpace, rng: np.random.Generator, duration: float, speed: float) -> Layout:
    """A random walk long enough for the whole episode; the goal starts at its beginning."""
    walk = random_walk(space, rng, OFFSET + speed * duration + 2 * STEP)
    return Layout(path=walk, closed=False, goal_speed=speed, subject=None, target_lead=OFFSET, kind="walk")


def random_walk(space: FreeSpace, rng: np.random.Generator, length: float) -> np.ndarray:
    """Vertices of a horizontal polyline of at least ``length`` metres whose pieces keep ``PATH_CLEARANCE``.

    Each piece turns by a random angle (small turns preferred); a dead end turns the walk back the way it came.
    A start that no piece can leave (a pocket between obstacles) is replaced by other free points; they are only
    drawn then, so every layout that worked from its first start keeps its random stream.
    """
    clearance = max(PATH_CLEARANCE, 1.0)
    start = space.free_points(rng, 1, clearance, "the follow task's start")[0]
    walk = _walk_from(space, rng, start, length)
    if walk is None:
        for other in space.free_points(rng, START_TRIES, clearance, "the follow task's start", minimum=1):
            walk = _walk_from(space, rng, other, length)
            if walk is not None:
                break
    if walk is None:
        raise NoRoom(
            f"scene {space.scene.name!r} has no room for the follow task: no {STEP:g} m straight path keeping "
            f"{PATH_CLEARANCE:g} m from obstacles leaves the start {np.round(start, 2).tolist()} or any of "
            f"{START_TRIES} other free points"
        )
    return walk


def _walk_from(space: FreeSpace, rng: np.random.Generator, start: np.ndarray, length: float) -> np.ndarray | None:
    """The random walk from ``start``, or None when no piece can leave it."""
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
            return None
        pts.append(nxt)
        total += STEP
    return np.array(pts)
