"""Task settings (:class:`TaskSpec`) and the per-task definitions: defaults, speed limits, obstacle launchers."""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from fly360.errors import Fly360Error, require_number
from fly360.scene.generators import EVAL_ENVS, generate
from fly360.scene.io import load_scene
from fly360.scene.primitives import Scene
from fly360.sim.launcher import LaunchSettings
from fly360.tasks import film, follow, hover
from fly360.tasks.layout import Layout
from fly360.tasks.placement import FreeSpace

LayoutFn = Callable[[FreeSpace, np.random.Generator, "TaskSpec"], Layout]  # (free space, rng, resolved spec)


@dataclass(frozen=True)
class TaskDef:
    layout: LayoutFn
    default_objects: int
    default_speed: float
    speed_means: str  # what --speed sets
    aim: str  # "drone": obstacles thrown at the drone; "path": at the goal path ahead (crossing it)
    elevation: tuple[float, float]
    obstacle_speed: float | None = None  # fixed obstacle speed when --speed means something else


TASKS: dict[str, TaskDef] = {
    "hover": TaskDef(hover.layout, 3, 2.5, "obstacle speed", "drone", (-5.0, 40.0)),
    "follow": TaskDef(follow.layout, 2, 1.5, "target speed", "drone", (-5.0, 40.0), obstacle_speed=2.5),
    "film": TaskDef(film.layout, 3, 3.0, "obstacle speed", "path", (-5.0, 15.0)),
}
ENVS = EVAL_ENVS


@dataclass(frozen=True)
class TaskSpec:
    """One benchmark setting's task and world. ``None`` fields take the task's defaults (:meth:`resolved`)."""

    task: str
    env: str = "park"
    scene_file: str | None = None  # a user's scene file (docs/architecture.md) instead of the procedural ``env``
    objects: int | None = None  # launched spheres (K)
    speed: float | None = None  # hover / film: obstacle speed; follow: target speed (m/s)
    radius: float = 0.3  # launched sphere radius (m)
    duration: float = 120.0  # s
    density: float = 1.0  # procedural world density
    offset: tuple[float, float] | None = None  # follow: goal (forward, left) m in the target's heading frame

    def resolved(self) -> TaskSpec:
        """Validated copy with defaults filled in; bad values raise :class:`Fly360Error`."""
        if self.task not in TASKS:
            raise Fly360Error(f"unknown task {self.task!r} (one of {', '.join(TASKS)})")
        if self.scene_file is None and self.env not in ENVS:
            raise Fly360Error(f"unknown env {self.env!r} (one of {', '.join(ENVS)}, or --scene FILE.json)")
        d = TASKS[self.task]
        spec = replace(
            self,
            objects=d.default_objects if self.objects is None else self.objects,
            speed=d.default_speed if self.speed is None else self.speed,
            env="file" if self.scene_file is not None else self.env,
            offset=_offset(self),
        )
        if isinstance(spec.objects, bool) or not isinstance(spec.objects, int) or not 0 <= spec.objects <= 64:
            raise Fly360Error(f"objects must be an integer in 0..64, got {spec.objects!r}")
        for name in ("speed", "radius", "duration", "density"):
            require_number(getattr(spec, name), name, positive=True)
        return spec

    @property
    def max_speed(self) -> float:
        """Clip of the target velocity (m/s): enough to keep up with a moving goal."""
        if self.task == "hover":
            return 2.0
        goal_speed = self.speed if self.task == "follow" else film.PATH_SPEED
        return float(goal_speed) + 2.0

    def launch_settings(self) -> LaunchSettings:
        d = TASKS[self.task]
        speed = d.obstacle_speed if d.obstacle_speed is not None else self.speed
        return LaunchSettings(int(self.objects), float(self.radius), float(speed), elevation=d.elevation)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["offset"] = None if self.offset is None else list(self.offset)
        return d


def _offset(spec: TaskSpec) -> tuple[float, float] | None:
    """The follow task's offset (default :data:`follow.OFFSET`); other tasks take none."""
    if spec.task != "follow":
        if spec.offset is not None:
            raise Fly360Error(f"offset applies to the follow task only, not {spec.task!r}")
        return None
    if spec.offset is None:
        return follow.OFFSET
    values = tuple(spec.offset)
    if len(values) != 2:
        raise Fly360Error(f"offset must be (forward, lateral) in metres, got {spec.offset!r}")
    for name, v in zip(("forward", "lateral"), values, strict=True):
        if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v):
            raise Fly360Error(f"offset {name} must be a finite number of metres, got {v!r}")
    return (float(values[0]), float(values[1]))


def world(spec: TaskSpec, seed: int) -> Scene:
    """The static world of one trial: the procedural ``env`` for ``seed``, or the user's scene file."""
    if spec.scene_file is not None:
        path = Path(spec.scene_file)
        if not path.is_file():
            raise Fly360Error(f"scene file {path} not found")
        return load_scene(path)
    return _generated(spec.env, int(seed), float(spec.density))


_CACHE: dict[tuple[str, int, float], Scene] = {}


def _generated(env: str, seed: int, density: float) -> Scene:
    """Procedural worlds are deterministic and read-only here, so a suite generates each one once."""
    key = (env, seed, density)
    if key not in _CACHE:
        if len(_CACHE) > 256:
            _CACHE.clear()
        _CACHE[key] = generate(env, seed, density)
    return _CACHE[key]
