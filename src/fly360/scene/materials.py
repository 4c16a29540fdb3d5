"""Material table: names used in scene files -> integer ids and albedo colours for the RGB renderer.

Unknown names fall back to grey (id 0). ``texture`` marks materials the RGB renderer modulates with a
procedural pattern (ground noise, bark stripes, brick courses).
"""

from __future__ import annotations

import numpy as np

# name: (albedo rgb in [0, 1], texture strength in [0, 1])
MATERIALS: dict[str, tuple[tuple[float, float, float], float]] = {
    "grey": ((0.5, 0.5, 0.5), 0.0),
    "grass": ((0.30, 0.52, 0.22), 0.35),
    "dirt": ((0.45, 0.36, 0.25), 0.35),
    "asphalt": ((0.22, 0.22, 0.24), 0.25),
    "concrete": ((0.62, 0.61, 0.58), 0.15),
    "floor": ((0.55, 0.55, 0.52), 0.2),
    "foliage": ((0.20, 0.45, 0.16), 0.3),
    "bark": ((0.36, 0.25, 0.16), 0.3),
    "wood": ((0.55, 0.38, 0.22), 0.2),
    "metal": ((0.60, 0.63, 0.66), 0.05),
    "rust": ((0.55, 0.30, 0.18), 0.2),
    "brick": ((0.62, 0.30, 0.22), 0.3),
    "glass": ((0.45, 0.58, 0.66), 0.05),
    "paint-red": ((0.75, 0.15, 0.12), 0.0),
    "paint-blue": ((0.15, 0.25, 0.70), 0.0),
    "paint-yellow": ((0.85, 0.72, 0.15), 0.0),
    "plastic": ((0.80, 0.80, 0.78), 0.0),
    "stone": ((0.50, 0.48, 0.45), 0.25),
    "ceiling": ((0.80, 0.80, 0.78), 0.05),
}
NAMES: tuple[str, ...] = tuple(MATERIALS)
_INDEX = {name: i for i, name in enumerate(NAMES)}


def material_id(name: str) -> int:
    """Integer id of a material name (0, grey, for unknown names)."""
    return _INDEX.get(name, 0)


def albedo_table() -> np.ndarray:
    """``(M, 3)`` float32 albedo per material id."""
    return np.array([MATERIALS[n][0] for n in NAMES], dtype=np.float32)


def texture_table() -> np.ndarray:
    """``(M,)`` float32 texture strength per material id."""
    return np.array([MATERIALS[n][1] for n in NAMES], dtype=np.float32)
