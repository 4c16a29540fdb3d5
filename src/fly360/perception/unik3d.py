"""``unik3d`` depth backend: the UniK3D universal-camera model (Piccinelli et al., CVPR 2025) on ERP input.

The ``unik3d`` package is optional and imported only here, when the backend is built. The ERP panorama is
described to the model as a ``Spherical`` camera spanning 360 x 180 degrees (params
``[fx, fy, cx, cy, W, H, hfov/2, vfov/2]``; the first four are unused for a full panorama), RGB goes in as
0-255 values with the model's own normalisation (``normalize=True``), and the backend returns the model's
``distance`` output: radial distance along each ray, which is what the policy's ERP convention wants
(its ``depth`` output is planar z and would be wrong for a panorama).
"""

from __future__ import annotations

import importlib
import math
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor

from fly360.errors import Fly360Error, require_number
from fly360.perception.base import Panorama

DEFAULT_MODEL = "lpiccinelli/unik3d-vitl"


def _import_unik3d() -> tuple[Any, Any]:
    try:
        models = importlib.import_module("unik3d.models")
        camera = importlib.import_module("unik3d.utils.camera")
    except ModuleNotFoundError as exc:
        raise Fly360Error(
            "the unik3d backend needs the UniK3D package (not installed here): install it from "
            "https://github.com/lpiccinelli-eth/UniK3D (`pip install -e .` in a clone), then pass --checkpoint "
            f"with a local model directory or a hub id such as {DEFAULT_MODEL} ({exc.name} is missing)"
        ) from None
    return models.UniK3D, camera.Spherical


class UniK3DBackend:
    """UniK3D on ERP panoramas; ``checkpoint`` is a local directory (``from_pretrained`` layout) or a hub id.

    ``resolution_level`` (0-9) trades detail for speed inside UniK3D; ``max_range`` clamps the output like the
    renderer's far plane; ``input_height`` is the ERP size the benchmark and depth-eval render for it (any
    ``H x 2H`` panorama works: UniK3D resizes internally and the distance comes back at the input's size).
    """

    name = "unik3d"

    def __init__(
        self,
        checkpoint: str | Path | None = None,
        *,
        device: str = "cpu",
        resolution_level: int | None = None,
        max_range: float = 30.0,
        input_height: int = 256,
    ) -> None:
        if resolution_level is not None and not (isinstance(resolution_level, int) and 0 <= resolution_level <= 9):
            raise Fly360Error(f"UniK3D resolution_level must be an integer in 0..9, got {resolution_level!r}")
        require_number(input_height, "UniK3D input_height", positive=True, integer=True)
        model_cls, self._spherical = _import_unik3d()
        source = DEFAULT_MODEL if checkpoint is None else str(checkpoint)
        looks_local = checkpoint is not None and (
            Path(source).exists() or source.startswith((".", "/", "~")) or source.count("/") != 1
        )
        if looks_local and not Path(source).expanduser().is_dir():
            raise Fly360Error(
                f"UniK3D checkpoint directory {source} does not exist (give a local from_pretrained directory "
                f"or a hub id such as {DEFAULT_MODEL})"
            )
        try:
            model = model_cls.from_pretrained(str(Path(source).expanduser()) if looks_local else source)
        except (OSError, ValueError) as exc:
            where = "local directory" if looks_local else "hub id (no local directory of that name)"
            raise Fly360Error(f"cannot load UniK3D model {source!r} as a {where}: {exc}") from None
        if resolution_level is not None:
            model.resolution_level = int(resolution_level)
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.max_range = float(max_range)
        self.source = source
        self.input_shape = (input_height, 2 * input_height)  # the panorama size callers render for it

    def camera(self, height: int, width: int) -> Any:
        """The full-sphere ``Spherical`` camera of an ``height x width`` ERP image."""
        params = torch.tensor([0.0, 0.0, 0.0, 0.0, width, height, math.pi, math.pi / 2], device=self.device)
        return self._spherical(params=params)

    @torch.no_grad()
    def estimate(self, panorama: Panorama) -> Tensor:
        rgb = panorama.rgb
        b, _, h, w = rgb.shape
        out = self.model.infer(rgb.to(self.device, torch.float32) * 255.0, camera=self.camera(h, w), normalize=True)
        if not isinstance(out, dict) or "distance" not in out:
            keys = sorted(out) if isinstance(out, dict) else type(out).__name__
            raise Fly360Error(f"UniK3D returned no 'distance' output (got {keys}); this UniK3D version is unsupported")
        dist = out["distance"].to(torch.float32)
        if dist.dim() == 3:
            dist = dist.unsqueeze(1)
        if dist.dim() != 4 or dist.shape[0] != b or dist.shape[1] != 1:
            raise Fly360Error(f"UniK3D distance has shape {tuple(dist.shape)}, expected ({b}, 1, H, W)")
        if tuple(dist.shape[-2:]) != (h, w):
            dist = F.interpolate(dist, size=(h, w), mode="bilinear", align_corners=False)
        dist = dist[:, 0].to(rgb.device)
        if not bool(torch.isfinite(dist).all()):
            raise Fly360Error("UniK3D returned non-finite distances")
        return dist.clamp(0.0, self.max_range)
