"""Procedural worlds: ``generate(env, seed, density)`` for the training clutter and the evaluation worlds.

Each world lives in its own module (``train``, ``park``, ``forest``, ``urban``, ``factory``) exposing
``generate(rng, name, density, **options) -> Scene``; shared placement and spawn-point logic is in
:mod:`.builder`, shared compound objects (trees, lamp posts, bushes) in :mod:`.objects`.

Determinism: the random stream is ``numpy.random.default_rng([crc32(env), seed])``, so the same
``(env, seed, density, options)`` always gives the identical scene, and every env has its own seed space
(``train`` seed 0 shares nothing with ``park`` seed 0).
"""

from __future__ import annotations

import inspect
import zlib
from collections.abc import Callable

import numpy as np

from fly360.errors import Fly360Error, require_number
from fly360.scene.generators import factory, forest, park, train, urban
from fly360.scene.generators.builder import CLEARANCE, SPAWN_COUNT, SPAWN_HEIGHTS, find_spawn_points
from fly360.scene.primitives import Scene

ENVS: dict[str, Callable[..., Scene]] = {
    "train": train.generate,
    "park": park.generate,
    "forest": forest.generate,
    "urban": urban.generate,
    "factory": factory.generate,
}
EVAL_ENVS = ("park", "forest", "urban", "factory")

__all__ = ["CLEARANCE", "ENVS", "EVAL_ENVS", "SPAWN_COUNT", "SPAWN_HEIGHTS", "find_spawn_points", "generate"]


def generate(env: str, seed: int, density: float = 1.0, *, spawn_count: int = SPAWN_COUNT, **options: object) -> Scene:
    """The world ``env`` for ``seed``; ``density`` scales the number of objects (1 = the nominal world,
    about 60-150 primitives for the evaluation worlds). ``options`` go to the world (``train``: ``kind``,
    ``moving``, ``max_speed``). The scene's ``spawn_points`` are at least :data:`CLEARANCE` from
    everything at heights :data:`SPAWN_HEIGHTS` above the ground; ask for fewer (``spawn_count``) to
    generate faster (the free-space check dominates the cost)."""
    if env not in ENVS:
        raise Fly360Error(f"unknown env {env!r} (one of {', '.join(ENVS)})")
    require_number(seed, "seed", integer=True)
    require_number(density, "density", positive=True)
    fn = ENVS[env]
    try:
        inspect.signature(fn).bind(None, "", 1.0, **options)
    except TypeError:
        allowed = [p for p in inspect.signature(fn).parameters if p not in ("rng", "name", "density")]
        raise Fly360Error(
            f"env {env!r} takes options {', '.join(allowed) or '(none)'}; got {', '.join(options)}"
        ) from None
    rng = np.random.default_rng([zlib.crc32(env.encode()), int(seed)])
    require_number(spawn_count, "spawn_count", integer=True)
    scene = fn(rng, f"{env}-{int(seed):04d}", float(density), **options)
    scene.spawn_points = find_spawn_points(scene, rng, count=spawn_count)
    return scene
