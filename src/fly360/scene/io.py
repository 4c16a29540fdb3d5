"""Scene files (docs/architecture.md, Scene files): JSON read/write with validation.

Every bad file is refused with :class:`Fly360Error` naming the file, the entry (``cylinders[3].radius``)
and the problem. Policy decisions:

- ``version`` is required and must be 1.
- Unknown keys, at the top level and inside entries, are **rejected**: a typo such as ``"sphere"`` or
  ``"velocty"`` would otherwise silently drop obstacles or motion.
- ``name`` defaults to ``"scene"``; ``ground`` absent means the default ground (z = 0, ``grass``);
  ``ground: null`` means no ground; ``ceiling`` absent or null means none. Primitive lists may be absent.
- Inside entries ``material`` defaults to ``"grey"``, ``velocity`` to zero, cylinder ``axis`` to ``"z"``,
  box ``yaw`` to 0. Unknown material names are accepted (the renderer draws them grey).
- Optional extras of :class:`Scene`: ``bounds`` ``[xmin, xmax, ymin, ymax]`` (or null) and
  ``spawn_points`` (list of ``[x, y, z]``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from fly360.errors import Fly360Error
from fly360.scene.primitives import AXES, Box, Cylinder, Plane, Scene, Sphere

VERSION = 1
TOP_LEVEL_KEYS = ("version", "name", "ground", "ceiling", "spheres", "cylinders", "boxes", "bounds", "spawn_points")


class _Reader:
    """Validating accessors that name ``source: entry: problem`` in every error."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, where: str, problem: str) -> Fly360Error:
        return Fly360Error(f"{self.source}: {where}: {problem}" if where else f"{self.source}: {problem}")

    def obj(self, value: Any, where: str, required: tuple[str, ...], optional: tuple[str, ...]) -> dict:
        if not isinstance(value, dict):
            raise self.fail(where, f"expected an object, got {_kind(value)}")
        for key in required:
            if key not in value:
                raise self.fail(where, f"missing required key '{key}'")
        unknown = [k for k in value if k not in required and k not in optional]
        if unknown:
            allowed = ", ".join(required + optional)
            raise self.fail(where, f"unknown key '{unknown[0]}' (allowed: {allowed})")
        return value

    def number(self, value: Any, where: str) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(where, f"expected a number, got {_kind(value)}")
        if not math.isfinite(value):
            raise self.fail(where, f"must be finite, got {value}")
        return float(value)

    def positive(self, value: Any, where: str) -> float:
        x = self.number(value, where)
        if x <= 0.0:
            raise self.fail(where, f"must be > 0, got {x}")
        return x

    def vec3(self, value: Any, where: str, *, positive: bool = False) -> tuple[float, float, float]:
        if not isinstance(value, list | tuple) or len(value) != 3:
            got = f"a list of length {len(value)}" if isinstance(value, list | tuple) else _kind(value)
            raise self.fail(where, f"expected a list of 3 numbers, got {got}")
        check = self.positive if positive else self.number
        x, y, z = (check(v, f"{where}[{i}]") for i, v in enumerate(value))
        return x, y, z

    def string(self, value: Any, where: str) -> str:
        if not isinstance(value, str):
            raise self.fail(where, f"expected a string, got {_kind(value)}")
        return value

    def entries(self, d: dict, key: str) -> list:
        value = d.get(key)
        if value is None:
            return []
        if not isinstance(value, list):
            raise self.fail(key, f"expected a list, got {_kind(value)}")
        return value


def _kind(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, int | float) and not isinstance(value, bool):
        return f"the number {value!r}"
    return {bool: "a boolean", str: "a string", list: "a list", dict: "an object"}.get(type(value), repr(value))


def scene_from_dict(d: Any, source: str = "<scene>") -> Scene:
    """Validate a parsed scene file and build the :class:`Scene` (``source`` names it in errors)."""
    r = _Reader(source)
    if not isinstance(d, dict):
        raise r.fail("", f"a scene file must hold one JSON object, got {_kind(d)}")
    r.obj(d, "", ("version",), TOP_LEVEL_KEYS[1:])
    if isinstance(d["version"], bool) or d["version"] != VERSION:
        raise r.fail("version", f"unsupported version {d['version']!r} (this build reads version {VERSION})")

    def plane(key: str) -> Plane | None:
        e = r.obj(d[key], key, ("z",), ("material",))
        return Plane(r.number(e["z"], f"{key}.z"), r.string(e.get("material", "grey"), f"{key}.material"))

    ground = plane("ground") if d.get("ground") is not None else (None if "ground" in d else Scene().ground)
    ceiling = plane("ceiling") if d.get("ceiling") is not None else None
    if ground is not None and ceiling is not None and ceiling.z <= ground.z:
        raise r.fail("ceiling.z", f"ceiling ({ceiling.z}) must be above the ground ({ground.z})")

    def common(e: dict, w: str) -> dict:
        return {
            "center": r.vec3(e["center"], f"{w}.center"),
            "material": r.string(e.get("material", "grey"), f"{w}.material"),
            "velocity": r.vec3(e.get("velocity", [0.0, 0.0, 0.0]), f"{w}.velocity"),
        }

    spheres = []
    for i, e in enumerate(r.entries(d, "spheres")):
        w = f"spheres[{i}]"
        r.obj(e, w, ("center", "radius"), ("material", "velocity"))
        spheres.append(Sphere(radius=r.positive(e["radius"], f"{w}.radius"), **common(e, w)))
    cylinders = []
    for i, e in enumerate(r.entries(d, "cylinders")):
        w = f"cylinders[{i}]"
        r.obj(e, w, ("center", "radius", "half_length"), ("axis", "material", "velocity"))
        axis = e.get("axis", "z")
        if axis not in AXES:
            raise r.fail(f"{w}.axis", f"unknown axis {axis!r} (one of {', '.join(AXES)})")
        radius, half = r.positive(e["radius"], f"{w}.radius"), r.positive(e["half_length"], f"{w}.half_length")
        cylinders.append(Cylinder(radius=radius, half_length=half, axis=axis, **common(e, w)))
    boxes = []
    for i, e in enumerate(r.entries(d, "boxes")):
        w = f"boxes[{i}]"
        r.obj(e, w, ("center", "half_extents"), ("yaw", "material", "velocity"))
        half = r.vec3(e["half_extents"], f"{w}.half_extents", positive=True)
        boxes.append(Box(half_extents=half, yaw=r.number(e.get("yaw", 0.0), f"{w}.yaw"), **common(e, w)))

    bounds = None
    if d.get("bounds") is not None:
        b = d["bounds"]
        if not isinstance(b, list | tuple) or len(b) != 4:
            raise r.fail("bounds", "expected [xmin, xmax, ymin, ymax]")
        bounds = tuple(r.number(v, f"bounds[{i}]") for i, v in enumerate(b))
        if not (bounds[0] < bounds[1] and bounds[2] < bounds[3]):
            raise r.fail("bounds", f"need xmin < xmax and ymin < ymax, got {list(bounds)}")
    spawn = [r.vec3(p, f"spawn_points[{i}]") for i, p in enumerate(r.entries(d, "spawn_points"))]
    name = r.string(d.get("name", "scene"), "name")
    return Scene(name, ground, ceiling, spheres, cylinders, boxes, bounds, spawn)  # type: ignore[arg-type]


def scene_to_dict(scene: Scene) -> dict:
    """The file form of ``scene`` (velocity written only for moving primitives; extras only when set)."""

    def vec(v: Any) -> list[float]:
        return [float(x) for x in v]

    def common(p: Sphere | Cylinder | Box) -> dict:
        out = {"material": p.material}
        if any(float(x) != 0.0 for x in p.velocity):
            out["velocity"] = vec(p.velocity)
        return out

    def plane(p: Plane | None) -> dict | None:
        return None if p is None else {"z": float(p.z), "material": p.material}

    d: dict[str, Any] = {
        "version": VERSION,
        "name": scene.name,
        "ground": plane(scene.ground),
        "ceiling": plane(scene.ceiling),
        "spheres": [{"center": vec(s.center), "radius": float(s.radius), **common(s)} for s in scene.spheres],
        "cylinders": [
            {"center": vec(c.center), "radius": float(c.radius), "half_length": float(c.half_length), "axis": c.axis}
            | common(c)
            for c in scene.cylinders
        ],
        "boxes": [
            {"center": vec(b.center), "half_extents": vec(b.half_extents), "yaw": float(b.yaw)} | common(b)
            for b in scene.boxes
        ],
    }
    if scene.bounds is not None:
        d["bounds"] = vec(scene.bounds)
    if scene.spawn_points:
        d["spawn_points"] = [vec(p) for p in scene.spawn_points]
    return d


def _dumps(d: dict) -> str:
    """JSON with one primitive per line: diffable and readable, far shorter than ``indent=2``."""
    parts = []
    for key, value in d.items():
        if isinstance(value, list) and value and isinstance(value[0], dict | list):
            items = ",\n    ".join(json.dumps(v, allow_nan=False) for v in value)
            parts.append(f'  "{key}": [\n    {items}\n  ]')
        else:
            parts.append(f'  "{key}": {json.dumps(value, allow_nan=False)}')
    return "{\n" + ",\n".join(parts) + "\n}\n"


def load_scene(path: str | Path) -> Scene:
    """Read and validate a scene file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise Fly360Error(f"{path}: no such scene file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise Fly360Error(f"{path}: cannot read scene file ({exc})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise Fly360Error(f"{path}: not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})") from None
    return scene_from_dict(data, source=str(path))


def save_scene(scene: Scene, path: str | Path) -> None:
    """Write ``scene`` as JSON; it is validated first, so an invalid scene never reaches disk."""
    path = Path(path)
    d = scene_to_dict(scene)
    scene_from_dict(d, source=f"{path} (scene being saved)")
    path.write_text(_dumps(d), encoding="utf-8")
