"""What a task places in a world for one trial: the goal path, the subject and the start pose."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from fly360.geometry import heading_to_world


@dataclass(frozen=True)
class Layout:
    """One trial's geometry (numpy, world frame).

    A point moves along ``path`` at ``goal_speed`` (0: a fixed hover point). Without ``offset`` that point is
    the goal. With ``offset`` it is a target (the follow task's walker): the goal is then rigidly attached to
    the target, ``offset = (forward, lateral)`` metres in the target's heading frame (its smoothed heading,
    ``heading_lag`` seconds), and the drone starts at the goal's first position. The yaw command points at
    ``subject`` when given, else at the target.
    """

    path: np.ndarray  # (N, 3) vertices (a single vertex for hover)
    closed: bool
    goal_speed: float  # m/s of the point moving along the path
    subject: np.ndarray | None  # (3,) fixed point to face
    offset: tuple[float, float] | None = None  # m, goal in the target's heading frame (forward, left)
    heading_lag: float = 0.0  # s, time constant of the target heading's first-order lag
    kind: str = ""  # "point", "walk", "orbit", "spline"

    @property
    def start(self) -> np.ndarray:
        """Where the drone starts: the goal at time 0."""
        first = np.asarray(self.path[0], np.float64)
        if self.offset is None:
            return first
        return first + offset_vector(self.offset, first_heading(self.path))

    def to_dict(self) -> dict:
        return {
            "kind": self.kind,
            "closed": self.closed,
            "goal_speed": self.goal_speed,
            "offset": None if self.offset is None else [float(x) for x in self.offset],
            "heading_lag": self.heading_lag,
            "subject": None if self.subject is None else [round(float(x), 4) for x in self.subject],
            "start": [round(float(x), 4) for x in self.start],
            "path": np.round(self.path, 4).tolist(),
        }


def first_heading(path: np.ndarray) -> float:
    """Heading (rad) of the first piece of ``path`` that has a length in the plane (0 if none has)."""
    d = np.diff(np.asarray(path, np.float64)[:, :2], axis=0)
    moving = np.flatnonzero(np.abs(d).sum(1) > 1e-9)
    return float(math.atan2(d[moving[0], 1], d[moving[0], 0])) if len(moving) else 0.0


def offset_vector(offset: tuple[float, float], heading: float) -> np.ndarray:
    """World-frame ``(3,)`` vector of ``(forward, left)`` metres in a frame with yaw ``heading``."""
    local = torch.tensor([offset[0], offset[1], 0.0], dtype=torch.float64)
    return heading_to_world(local, torch.tensor(heading, dtype=torch.float64)).numpy()


def heading_to(frm: np.ndarray, to: np.ndarray) -> float:
    """Yaw (rad) that faces ``to`` from ``frm`` (0 when they coincide in the plane)."""
    d = np.asarray(to) - np.asarray(frm)
    return math.atan2(d[1], d[0]) if abs(d[0]) + abs(d[1]) > 1e-9 else 0.0
