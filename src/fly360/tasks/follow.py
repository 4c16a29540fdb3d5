"""Dynamic target following: a target walks a random path through the clutter; the drone holds a rigid offset
in the target's own heading frame (by default 5 m in front of it), facing it.

The target's walk keeps clear of every obstacle (it is a walker), but the goal does not: at each turn of the
walk the goal swings round with the target's smoothed heading and sweeps through whatever stands beside the
path, so the drone has to stand off obstacles while it keeps as close to the goal as it safely can. Only the
drone's start (the goal at time 0) must be free.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from fly360.tasks.layout import Layout
from fly360.tasks.placement import FreeSpace, NoRoom

if TYPE_CHECKING:
    from fly360.tasks.spec import TaskSpec

OFFSET = (5.0, 0.0)  # m, default goal in the target's heading frame: 5 m in front of it
HEADING_LAG = 0.6  # s, time constant of the target heading the offset turns with (95% of a turn in 1.8 s)
START_CLEARANCE = 1.0  # m from the drone's start to every obstacle
WALK_TRIES = 16  # target walks drawn until one puts the drone's start in free space
PATH_CLEARANCE = 0.8  # m from the target's path to every obstacle
STEP = 4.0  # m per straight piece of the random walk
CANDIDATES = 24  # headings tried per piece
START_TRIES = 16  # other start points tried when the walk cannot leave the first one


def layout(space: FreeSpace, rng: np.random.Generator, spec: TaskSpec) -> Layout:
    """A target walk long enough for the whole episode whose goal at time 0 (the drone's start) is free."""
    offset = tuple(float(x) for x in (spec.offset if spec.offset is not None else OFFSET))
    length = float(spec.speed) * float(spec.duration) + 2 * STEP
    for _ in range(WALK_TRIES):
        walk = random_walk(space, rng, length)
        lay = Layout(path=walk, closed=False, goal_speed=float(spec.speed), subject=None, offset=offset,
                     heading_lag=HEADING_LAG, kind="walk")  # fmt: skip
        start = lay.start[None]
        if space.distance(start)[0] >= START_CLEARANCE and space.inside(start, START_CLEARANCE)[0]:
            return lay
    raise NoRoom(
        f"scene {space.scene.name!r} has no room for the follow task's start: the drone starts at the goal, "
        f"{offset[0]:g} m ahead of and {offset[1]:g} m left of the target, and in {WALK_TRIES} target walks that "
        f"point was never {START_CLEARANCE:g} m from every obstacle, "
        f"{space.z_range[0] - space.ground:g}-{space.z_range[1] - space.ground:g} m above the ground and inside "
        f"the bounds {tuple(round(b, 2) for b in space.bounds)} (try a smaller --offset)"
    )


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
