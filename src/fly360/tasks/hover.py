"""Hovering maintenance: hold a free point p* facing a subject while spheres are thrown at the drone."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from fly360.tasks.layout import Layout
from fly360.tasks.placement import FreeSpace

if TYPE_CHECKING:
    from fly360.tasks.spec import TaskSpec

HOVER_CLEARANCE = 1.0  # m from every obstacle to the hover point
SUBJECT_DISTANCE = 5.0  # m from the hover point to the subject it faces
PREFERRED_HEIGHT = 1.5  # m above ground: leave room to dodge down


def layout(space: FreeSpace, rng: np.random.Generator, spec: TaskSpec | None = None) -> Layout:
    """A free hover point (preferably at least 1.5 m high) and a subject 5 m away at a random azimuth."""
    pts = space.free_points(rng, 8, HOVER_CLEARANCE, "a hover point", minimum=1)
    high = pts[pts[:, 2] >= space.ground + PREFERRED_HEIGHT]
    p = (high if len(high) else pts)[0]
    azimuth = rng.uniform(-np.pi, np.pi)
    subject = p + SUBJECT_DISTANCE * np.array([np.cos(azimuth), np.sin(azimuth), 0.0])
    return Layout(path=p[None], closed=False, goal_speed=0.0, subject=subject, kind="point")
