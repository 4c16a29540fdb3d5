"""The one adapter between camera frames and the perception package: frame -> metric ERP depth for the policy.

``frame (V, S, S, 3) uint8`` -> stitched ERP RGB (``fly360.perception.panorama``) -> depth backend
(``fly360.perception.backends.make_backend``: ``oracle`` reads the SITL's truth depth, ``panodepth`` and
``unik3d`` estimate from RGB) -> min-pool downsampling to the policy's input size
(``fly360.perception.downsample``; the nearest surface in each block, so thin obstacles survive).
Everything the runtime knows about perception goes through :class:`Perception`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import Tensor

from fly360.cameras import dual_fisheye_rig
from fly360.deploy.sources import Frame
from fly360.errors import Fly360Error
from fly360.perception.backends import make_backend
from fly360.perception.base import DepthBackend, Panorama
from fly360.perception.downsample import downsample_depth
from fly360.perception.panorama import stitcher


class Perception:
    """Frame -> ``(1, 1, height, width)`` metres, at the policy's ERP size.

    ``backend``: a name for :func:`fly360.perception.backends.make_backend`, or a ready backend object.

    ``pano_height``: ERP height the backend works at (width twice that); default twice the policy's height
    for estimated depth, the truth depth's own height for ``oracle``. It must be a multiple of ``height``.
    """

    def __init__(self, backend: str | DepthBackend = "oracle", height: int = 64, width: int = 128, *,
                 checkpoint: str | None = None, device: str = "cpu", fisheye_fov: float = 200.0,
                 pano_height: int | None = None, **options: Any) -> None:  # fmt: skip
        if width != 2 * height:
            raise Fly360Error(f"the policy's input must be an ERP panorama (W = 2 H), got {height}x{width}")
        if isinstance(backend, str):
            backend = make_backend(backend, checkpoint=checkpoint, device=device, **options)
        self.backend, self.name, self.height, self.width = backend, backend.name, height, width
        self.fov, self.pano_height = fisheye_fov, pano_height

    def _pano_height(self, frame: Frame) -> int:
        if self.name == "oracle":
            if frame.depth is None:
                raise Fly360Error(
                    "the oracle backend needs truth depth with each frame (fly360 sitl sends it; a camera cannot): "
                    "use --depth panodepth or unik3d"
                )
            return int(frame.depth.shape[0])
        return self.pano_height or 2 * self.height

    def panorama(self, frame: Frame) -> Panorama:
        """The frame as an ERP :class:`Panorama` (RGB stitched from the fisheyes; truth depth when sent)."""
        h = self._pano_height(frame)
        images = torch.from_numpy(np.array(frame.rgb, np.uint8)).float().div_(255.0)[None]  # (1, V, S, S, 3)
        if frame.layout == "erp":
            rgb = images[:, 0].permute(0, 3, 1, 2)
            if rgb.shape[2] != h:
                rgb = torch.nn.functional.interpolate(
                    rgb, size=(h, 2 * h), mode="area" if rgb.shape[2] > h else "bilinear"
                )
        else:
            if images.shape[1] != 2:
                raise Fly360Error(f"a dual-fisheye frame has 2 views (front, back), got {images.shape[1]}")
            rig = dual_fisheye_rig(int(images.shape[2]), self.fov)
            rgb = stitcher(rig, h).rgb(images)
        depth = None if frame.depth is None else torch.from_numpy(np.array(frame.depth, np.float32))[None]
        if depth is not None and self.name != "oracle" and tuple(depth.shape[1:]) != (h, 2 * h):
            depth = None  # truth at another size: estimators do not read it
        return Panorama(rgb.clamp(0.0, 1.0), depth)

    @torch.no_grad()
    def __call__(self, frame: Frame) -> Tensor:
        depth = self.backend.estimate(self.panorama(frame))  # (1, h, 2h)
        if tuple(depth.shape[1:]) != (self.height, self.width):
            depth = downsample_depth(depth.float(), self.height, self.width, pool="min")
        return depth[:, None]
