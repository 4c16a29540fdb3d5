"""The one rendering entry point: :func:`render` (validation, backend dispatch, optional RGB)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor

from fly360.cameras import Rig
from fly360.errors import Fly360Error, require_number
from fly360.render.brute import render_torch, world_directions
from fly360.render.common import rig_tables
from fly360.render.shading import shade
from fly360.scene.primitives import SceneBatch

Backend = Literal["cpu", "torch"]
BACKENDS = ("cpu", "torch")


@dataclass(frozen=True)
class RenderResult:
    """``depth (B, V, H, W)`` float32 metres (ERP/fisheye: radial distance; pinhole/cube: planar depth;
    nothing hit within max range: max range; outside a fisheye's image circle: 0). ``rgb (B, V, H, W, 3)``
    float32 in [0, 1] when asked for, else ``None``."""

    depth: Tensor
    rgb: Tensor | None = None


def render(
    scenes: SceneBatch,
    rig: Rig,
    position: Tensor,
    rotation: Tensor,
    max_range: float,
    *,
    rgb: bool = False,
    backend: Backend = "cpu",
) -> RenderResult:
    """Render B environments, each its own scene and camera pose, with every view of ``rig``.

    ``position (B, 3)`` world metres and ``rotation (B, 3, 3)`` body-to-world give each body pose; views
    sit on the body at their mounts. ``backend="cpu"`` runs the numba rasteriser (results come back on
    the scenes' device); ``"torch"`` runs the brute-force ray caster on the scenes' device (CUDA works).
    Primitive velocities are ignored: pass ``scenes.moved(dt)`` to render a later instant.
    """
    _check(scenes, rig, position, rotation, max_range, backend)
    tables = rig_tables(rig)
    bsz, nv, (h, w) = scenes.batch_size, rig.num_views, rig.image_shape
    if backend == "cpu":
        from fly360.render.cpu import render_cpu  # numba import and compile only when used

        pos = position.detach().to("cpu", torch.float64).numpy()
        rot = rotation.detach().to("cpu", torch.float64).numpy()
        depth_np, ids_np = render_cpu(scenes, tables, pos, rot, float(max_range), rgb)
        depth = torch.from_numpy(depth_np).to(scenes.device)
        ids = None if ids_np is None else torch.from_numpy(ids_np).to(scenes.device)
    else:
        depth, ids = render_torch(scenes, tables, position.detach(), rotation.detach(), float(max_range), rgb)
    color = None
    if rgb:
        dev = scenes.device
        scale = torch.from_numpy(tables.scale).to(dev)
        radial = torch.where((scale > 0) & (depth < max_range), depth / scale.clamp_min(1e-12), max_range)
        dirs = world_directions(tables, rotation.detach().to(dev, torch.float32))
        color = shade(scenes, tables, dirs, position.detach(), radial, ids).reshape(bsz, nv, h, w, 3)
    return RenderResult(depth.reshape(bsz, nv, h, w), color)


def _check(scenes: SceneBatch, rig: Rig, position: Tensor, rotation: Tensor, max_range: float, backend: str) -> None:
    if not isinstance(scenes, SceneBatch):
        raise Fly360Error(f"render: scenes must be a SceneBatch, got {type(scenes).__name__}")
    if not isinstance(rig, Rig):
        raise Fly360Error(f"render: rig must be a fly360.cameras.Rig, got {type(rig).__name__}")
    if backend not in BACKENDS:
        raise Fly360Error(f"render: unknown backend {backend!r}; expected one of {', '.join(BACKENDS)}")
    try:
        _ = rig.image_shape  # mixed view sizes raise
    except ValueError as exc:
        raise Fly360Error(f"render: {exc}") from None
    bsz = scenes.batch_size
    for name, value, shape in (("position", position, (bsz, 3)), ("rotation", rotation, (bsz, 3, 3))):
        if not isinstance(value, Tensor):
            raise Fly360Error(f"render: {name} must be a torch tensor, got {type(value).__name__}")
        if tuple(value.shape) != shape:
            raise Fly360Error(
                f"render: {name} must have shape {shape} for a batch of {bsz} scenes, got {tuple(value.shape)}"
            )
        if not value.is_floating_point() or not bool(torch.isfinite(value).all()):
            raise Fly360Error(f"render: {name} must be finite floating-point values (got NaN/inf or integers)")
    require_number(max_range, "render: max_range (metres)", positive=True)
