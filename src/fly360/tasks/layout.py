"""What a task places in a world for one trial: the goal path, the subject and the start pose."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Layout:
    """One trial's geometry (numpy, world frame).

    The goal moves along ``path`` at ``goal_speed`` (0: a fixed hover point). The yaw command points at
    ``subject`` when given, else at the target, which runs ``target_lead`` metres of arc ahead of the goal.
    """

    path: np.ndarray  # (N, 3) vertices (a single vertex for hover)
    closed: bool
    goal_speed: float
    subject: np.ndarray | None  # (3,) fixed point to face
    target_lead: float = 0.0
    kind: str = ""  # "point", "walk", "orbit", "spline"

    @property
    def start(self) -> np.ndarray:
        return np.asarray(self.path[0], np.float64)

    def to_dict(self) -> dict:
        return {
            "kind": self.kind,
            "closed": self.closed,
            "goal_speed": self.goal_speed,
            "target_lead": self.target_lead,
            "subject": None if self.subject is None else [round(float(x), 4) for x in self.subject],
            "path": np.round(self.path, 4).tolist(),
        }


def heading_to(frm: np.ndarray, to: np.ndarray) -> float:
    """Yaw (rad) that faces ``to`` from ``frm`` (0 when they coincide in the plane)."""
    d = np.asarray(to) - np.asarray(frm)
    return math.atan2(d[1], d[0]) if abs(d[0]) + abs(d[1]) > 1e-9 else 0.0
