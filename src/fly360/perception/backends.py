"""Depth backends by name: ``make_backend('oracle' | 'panodepth' | 'unik3d', ...)``.

Heavy backends are imported only when asked for, so ``oracle`` works with nothing but torch installed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fly360.errors import Fly360Error
from fly360.perception.base import DepthBackend

BACKENDS = ("oracle", "panodepth", "unik3d")


def make_backend(
    name: str, *, checkpoint: str | Path | None = None, device: str = "cpu", **options: Any
) -> DepthBackend:
    """Build the depth backend ``name``.

    * ``oracle``: the renderer's truth depth plus a noise model (options: ``noise='none'|'gaussian'|'realistic'``,
      ``gamma``, ``seed``, ``max_range``, ...; see :class:`fly360.perception.oracle.OracleBackend`).
    * ``panodepth``: the network trained here; ``checkpoint`` is its directory (default: the shipped weights).
    * ``unik3d``: the UniK3D model; ``checkpoint`` is a local directory or a hub id (default the large model).
    """
    if name == "oracle":
        from fly360.perception.oracle import OracleBackend

        if checkpoint is not None:
            raise Fly360Error("the oracle depth backend takes no checkpoint (it reads the renderer's depth)")
        return OracleBackend(**options)
    if name == "panodepth":
        path = None if checkpoint is None else Path(checkpoint)
        if path is not None and not path.exists():
            raise Fly360Error(f"panodepth checkpoint {path} does not exist; train one with `fly360 train-depth`")
        from fly360.perception.panodepth import load_backend

        # checkpoint None: the shipped weights (weights/panodepth), with their own clear error if absent
        return load_backend(path, device=device, **options)
    if name == "unik3d":
        from fly360.perception.unik3d import UniK3DBackend

        return UniK3DBackend(checkpoint, device=device, **options)
    raise Fly360Error(f"unknown depth backend {name!r}; expected one of {', '.join(BACKENDS)}")


def backend_input_shape(backend: DepthBackend) -> tuple[int, int] | None:
    """The ERP ``(H, W)`` a backend works at, when it has one: an ``input_shape`` attribute, or a network config
    with ``height`` / ``width`` (panodepth). ``None``: any size (oracle), the caller chooses."""
    shape = getattr(backend, "input_shape", None)
    if shape is not None:
        return int(shape[0]), int(shape[1])
    config = getattr(backend, "config", None)
    if config is not None and hasattr(config, "height") and hasattr(config, "width"):
        return int(config.height), int(config.width)
    return None
