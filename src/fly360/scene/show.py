"""Top-down pictures of scenes (matplotlib, Agg) for a person to check a world, and later its trajectories.

Primitives are drawn to scale (boxes turned by their yaw) in their material's colour, from low to high
tops so the top-most object of a column is seen. Height is readable three ways: objects whose bottom is
above :data:`OVERHEAD` (canopies, beams, pipes, bars, cables: the drone can pass below) are translucent
with a dashed outline, so the trunks and posts under them show through; overhead beams, pipes and bars
(long and thin) are labelled with their bottom height (``@6.2m``); large blocks at least 3 m tall with their top height
(``23m``). Moving primitives get a red arrow (displacement over :data:`MOTION_SECONDS`).
"""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from fly360.errors import Fly360Error
from fly360.scene.materials import MATERIALS
from fly360.scene.primitives import Box, Cylinder, Scene, Sphere

OVERHEAD = 1.5  # m above ground: objects starting higher are drawn as overhead
MOTION_SECONDS = 2.0  # velocity arrows show the displacement over this time
MAX_LABELS = 40


def _colour(material: str) -> tuple[float, float, float]:
    return MATERIALS.get(material, MATERIALS["grey"])[0]


def _footprint(p: Sphere | Cylinder | Box) -> tuple[np.ndarray | None, float, float, float]:
    """``(polygon or None for a circle, radius, bottom z, top z)``."""
    cx, cy, cz = p.center
    if isinstance(p, Sphere):
        return None, p.radius, cz - p.radius, cz + p.radius
    if isinstance(p, Cylinder):
        if p.axis == "z":
            return None, p.radius, cz - p.half_length, cz + p.half_length
        hx, hy = (p.half_length, p.radius) if p.axis == "x" else (p.radius, p.half_length)
        corners = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]]) + (cx, cy)
        return corners, 0.0, cz - p.radius, cz + p.radius
    hx, hy, hz = p.half_extents
    c, s = math.cos(p.yaw), math.sin(p.yaw)
    local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
    corners = local @ np.array([[c, s], [-s, c]]) + (cx, cy)
    return corners, 0.0, cz - hz, cz + hz


def _rect_area(corners: np.ndarray) -> float:
    (ax, ay), (bx, by) = corners[1] - corners[0], corners[3] - corners[0]
    return abs(ax * by - ay * bx)


def _is_bar(corners: np.ndarray) -> bool:
    """Long and thin (beams, pipes, bars, cables, lamp arms): the overhead objects worth a height label."""
    a, b = sorted((np.linalg.norm(corners[1] - corners[0]), np.linalg.norm(corners[3] - corners[0])))
    return a <= 0.8 and b >= 4.0 * a


def _trajectories(trajectory: Any) -> list[np.ndarray]:
    if trajectory is None:
        return []
    items = trajectory if isinstance(trajectory, list | tuple) else [trajectory]
    out = []
    for k, t in enumerate(items):
        a = np.asarray(t, dtype=float)
        if a.ndim != 2 or a.shape[1] not in (2, 3) or len(a) == 0:
            raise Fly360Error(f"trajectory {k}: expected an (N, 2) or (N, 3) array, got shape {a.shape}")
        if not np.isfinite(a).all():
            raise Fly360Error(f"trajectory {k}: contains NaN or inf")
        out.append(a[:, :2])
    return out


def draw_top_down(
    scene: Scene,
    path: str | Path,
    *,
    trajectory: Any = None,
    title: str | None = None,
    dpi: int = 110,
) -> None:
    """Save a top-down picture of ``scene`` to ``path`` (format from the suffix, e.g. ``.png``).

    ``trajectory``: one ``(N, 2)``/``(N, 3)`` array of world positions or a list of them (drawn as lines
    with a start dot and an end star)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle, Patch, Polygon, Rectangle
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

    tracks = _trajectories(trajectory)
    gz = scene.ground.z if scene.ground is not None else 0.0
    prims: list[Sphere | Cylinder | Box] = [*scene.spheres, *scene.cylinders, *scene.boxes]
    shapes = [(p, *_footprint(p)) for p in prims]
    if scene.bounds is not None:
        x0, x1, y0, y1 = scene.bounds
    elif prims:
        pts = np.array([p.center[:2] for p in prims])
        (x0, y0), (x1, y1) = pts.min(0) - 5.0, pts.max(0) + 5.0
    else:
        x0, x1, y0, y1 = -10.0, 10.0, -10.0, 10.0
    span = max(x1 - x0, y1 - y0)

    aspect = (y1 - y0) / (x1 - x0)
    fig, ax = plt.subplots(figsize=(11.0, max(4.0, 8.0 * aspect) + 0.6))
    ax.set_facecolor(np.array(_colour(scene.ground.material)) * 0.5 + 0.5 if scene.ground else "white")

    # Low to high, so the top-most object of a column is seen; overhead ones are translucent.
    labels: list[tuple[float, float, float, str]] = []
    for p, poly, radius, bottom, top in sorted(shapes, key=lambda s: s[4]):
        is_over = bottom - gz > OVERHEAD
        style = {
            "facecolor": _colour(p.material),
            "edgecolor": "black",
            "linewidth": 0.5,
            "alpha": 0.45 if is_over else 0.95,
            "linestyle": "--" if is_over else "-",
        }
        patch = Circle(p.center[:2], radius, **style) if poly is None else Polygon(poly, closed=True, **style)
        ax.add_patch(patch)
        area = math.pi * radius**2 if poly is None else _rect_area(poly)
        if is_over and poly is not None and _is_bar(poly):
            labels.append((area, p.center[0], p.center[1], f"@{bottom - gz:.1f}m"))
        elif not is_over and isinstance(p, Box) and area >= 1.0 and top - gz >= 3.0:
            labels.append((area, p.center[0], p.center[1], f"{top - gz:.0f}m"))
        if any(v != 0.0 for v in p.velocity):
            vx, vy = p.velocity[0] * MOTION_SECONDS, p.velocity[1] * MOTION_SECONDS
            ax.annotate(
                "", xy=(p.center[0] + vx, p.center[1] + vy), xytext=p.center[:2],
                arrowprops={"arrowstyle": "->", "color": "red", "lw": 1.2}, zorder=5,
            )  # fmt: skip
    for _, x, y, text in sorted(labels, reverse=True)[:MAX_LABELS]:
        ax.text(x, y, text, fontsize=6, ha="center", va="center", zorder=6, color="black",
                bbox={"boxstyle": "round,pad=0.1", "fc": "white", "ec": "none", "alpha": 0.6})  # fmt: skip

    if scene.bounds is not None:
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, edgecolor="black", linestyle=":", lw=1.0))
    if scene.spawn_points:
        sp = np.array(scene.spawn_points)
        ax.scatter(sp[:, 0], sp[:, 1], marker="x", s=28, c="magenta", linewidths=1.5, zorder=7)
    for k, t in enumerate(tracks):
        colour = plt.cm.tab10(k % 10)
        ax.plot(t[:, 0], t[:, 1], "-", color=colour, lw=1.5, zorder=8)
        ax.plot(*t[0], "o", color=colour, ms=5, zorder=8)
        ax.plot(*t[-1], "*", color=colour, ms=9, zorder=8)

    margin = 0.03 * span
    ax.set_xlim(x0 - margin, x1 + margin)
    ax.set_ylim(y0 - margin, y1 + margin)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(True, lw=0.3, alpha=0.5)
    bar = next(v for v in (1, 2, 5, 10, 20, 50, 100, 200, 500) if v >= span / 8)
    ax.add_artist(
        AnchoredSizeBar(ax.transData, bar, f"{bar} m", "lower left", pad=0.4, frameon=True, size_vertical=span / 200)
    )

    counts = Counter(p.material for p in prims)
    handles: list[Any] = [
        Patch(facecolor=_colour(m), edgecolor="black", label=f"{m} ({n})") for m, n in counts.most_common()
    ]
    handles += [
        Patch(facecolor="white", edgecolor="black", label=f"reaches below {OVERHEAD:g} m"),
        Patch(facecolor="white", edgecolor="black", linestyle="--", alpha=0.6, label="overhead (@ bottom height)"),
    ]
    if scene.spawn_points:
        handles.append(
            Line2D([], [], marker="x", color="magenta", ls="", label=f"spawn points ({len(scene.spawn_points)})")
        )
    if any(any(v != 0.0 for v in p.velocity) for p in prims):
        handles.append(Line2D([], [], color="red", label=f"velocity x {MOTION_SECONDS:.0f} s"))
    if tracks:
        handles.append(Line2D([], [], color=plt.cm.tab10(0), marker="o", label="trajectory (start o, end *)"))
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, frameon=False)

    ground = f"ground {scene.ground.material} z={scene.ground.z:g}" if scene.ground else "no ground"
    ceiling = f", ceiling z={scene.ceiling.z:g} m" if scene.ceiling else ""
    n = f"{len(prims)} primitives ({len(scene.spheres)} spheres, {len(scene.cylinders)} cyl., {len(scene.boxes)} boxes)"
    ax.set_title(title or f"{scene.name}: {n}\n{ground}{ceiling}; labels: top height of blocks", fontsize=9)
    fig.tight_layout()
    path = Path(path)
    try:
        fig.savefig(path, dpi=dpi)
    except (OSError, ValueError) as exc:
        raise Fly360Error(f"{path}: cannot write picture ({exc})") from None
    finally:
        plt.close(fig)
