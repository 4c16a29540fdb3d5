"""Batched paths parametrised by arc length: the goal and target motion of every task.

A :class:`PathBatch` holds B polylines (padded to a common length). ``at(s)`` gives the position and unit
tangent at arc length ``s`` ``(B,)``: open paths clamp ``s`` to ``[0, length]``, closed loops wrap it.
A point moving with ``s = speed * t`` therefore moves at exactly ``speed`` along the path.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from fly360.geometry import wrap_angle


@dataclass(frozen=True)
class PathBatch:
    points: Tensor  # (B, N, 3) float64 vertices; a closed loop repeats its first vertex at the end
    arc: Tensor  # (B, N) float64 cumulative arc length at each vertex (padding repeats the total)
    length: Tensor  # (B,) float64 total length
    closed: Tensor  # (B,) bool

    @staticmethod
    def from_polylines(polylines: list[np.ndarray], closed: list[bool]) -> PathBatch:
        """Pack ``(N_i, 3)`` vertex arrays; a closed one is closed here (its first vertex appended)."""
        rows = []
        for pts, loop in zip(polylines, closed, strict=True):
            pts = np.asarray(pts, np.float64).reshape(-1, 3)
            if loop:
                pts = np.concatenate([pts, pts[:1]], 0)
            if len(pts) == 1:
                pts = np.concatenate([pts, pts], 0)
            rows.append(pts)
        n = max(len(r) for r in rows)
        padded = np.stack([np.concatenate([r, np.repeat(r[-1:], n - len(r), 0)], 0) for r in rows])
        seg = np.linalg.norm(np.diff(padded, axis=1), axis=-1)
        arc = np.concatenate([np.zeros((len(rows), 1)), np.cumsum(seg, 1)], 1)
        return PathBatch(
            torch.from_numpy(padded), torch.from_numpy(arc), torch.from_numpy(arc[:, -1].copy()),
            torch.tensor(closed, dtype=torch.bool),
        )  # fmt: skip

    @property
    def batch_size(self) -> int:
        return self.points.shape[0]

    def at(self, s: Tensor) -> tuple[Tensor, Tensor]:
        """Position ``(B, 3)`` and unit tangent ``(B, 3)`` (float64) at arc length ``s`` ``(B,)``."""
        s = torch.as_tensor(s, dtype=torch.float64).expand(self.batch_size)
        length = self.length
        wrapped = torch.remainder(s, length.clamp_min(1e-12))
        s = torch.where(self.closed, wrapped, s.clamp(min=0.0)).minimum(length)
        n = self.points.shape[1]
        idx = (torch.searchsorted(self.arc, s[:, None], right=True)[:, 0] - 1).clamp(0, n - 2)
        rows = torch.arange(self.batch_size)
        p0, p1 = self.points[rows, idx], self.points[rows, idx + 1]
        a0, a1 = self.arc[rows, idx], self.arc[rows, idx + 1]
        seg = (a1 - a0).clamp_min(1e-12)
        frac = ((s - a0) / seg).clamp(0.0, 1.0)
        tangent = (p1 - p0) / seg[:, None]
        tangent = torch.where((a1 - a0)[:, None] > 1e-12, tangent, torch.zeros_like(tangent))
        return p0 + frac[:, None] * (p1 - p0), tangent

    def heading(self, s: Tensor, length_scale: float) -> Tensor:
        """Smoothed heading (rad, about world z) ``(B,)`` float64 of a point at arc length ``s`` ``(B,)``.

        The heading of the piece under the point, passed through a first-order lag over arc length with
        ``length_scale`` metres (a lag of ``tau`` seconds at speed ``c`` is ``c * tau``): after a corner at arc
        ``s_k`` that turns by ``delta_k``, the heading has turned by ``delta_k * (1 - exp(-(s - s_k) / length_scale))``.
        Turns are taken in [-pi, pi) and accumulated, so the heading is continuous. ``length_scale`` 0 gives the
        pieces' own headings. Open paths only (a clamped ``s``, as :meth:`at`).
        """
        s = torch.as_tensor(s, dtype=torch.float64).expand(self.batch_size).clamp(min=0.0).minimum(self.length)
        seg = torch.diff(self.points, dim=1)  # (B, N-1, 3)
        raw = torch.atan2(seg[..., 1], seg[..., 0])
        real = torch.linalg.norm(seg[..., :2], dim=-1) > 1e-9
        # A zero-length piece (padding, a repeated vertex) keeps the heading of the piece before it.
        index = torch.where(real, torch.arange(raw.shape[1]).expand_as(raw), torch.zeros_like(raw, dtype=torch.long))
        index = torch.cummax(index, dim=1).values
        raw = torch.gather(raw, 1, index)
        turn = wrap_angle(torch.diff(raw, dim=1))  # (B, N-2), in [-pi, pi)
        corner = self.arc[:, 1:-1]  # arc length at each inner vertex
        passed = (s[:, None] - corner).clamp(min=0.0)
        if length_scale > 0:
            share = 1.0 - torch.exp(-passed / length_scale)
        else:
            share = (passed > 0).double()
        share = torch.where(s[:, None] > corner, share, torch.zeros_like(share))
        return raw[:, 0] + (turn * share).sum(1)


def catmull_rom_loop(control: np.ndarray, samples_per_segment: int = 16) -> np.ndarray:
    """Vertices of the closed uniform Catmull-Rom spline through ``control`` ``(M, 3)`` (no repeated end)."""
    control = np.asarray(control, np.float64)
    m = len(control)
    u = np.arange(samples_per_segment) / samples_per_segment
    out = []
    for k in range(m):
        p0, p1, p2, p3 = (control[(k + j) % m] for j in (-1, 0, 1, 2))
        out.append(
            0.5
            * (
                (2 * p1)[None]
                + np.outer(u, p2 - p0)
                + np.outer(u**2, 2 * p0 - 5 * p1 + 4 * p2 - p3)
                + np.outer(u**3, -p0 + 3 * p1 - 3 * p2 + p3)
            )
        )
    return np.concatenate(out, 0)


def circle(center: np.ndarray, radius: float, height: float, vertices: int = 96, phase: float = 0.0) -> np.ndarray:
    """Vertices ``(vertices, 3)`` of a horizontal counter-clockwise circle (an orbit) starting at ``phase``."""
    a = phase + 2 * np.pi * np.arange(vertices) / vertices
    c = np.asarray(center, np.float64)
    return np.stack([c[0] + radius * np.cos(a), c[1] + radius * np.sin(a), np.full_like(a, height)], -1)
