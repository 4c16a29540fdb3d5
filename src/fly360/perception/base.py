"""The one interface every depth backend implements: an RGB ERP panorama batch in, metric distance out.

Backends never normalise a depth map per frame (docs/architecture.md, Conventions): what comes out is radial distance in
metres along each ERP ray, ready for the policy's encoding ``3 / clamp(d, 0.3, 24) - 0.6``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import torch
from torch import Tensor

from fly360.errors import Fly360Error


@dataclass(frozen=True)
class Panorama:
    """A batch of ERP panoramas (row 0 at the top, centre column forward; docs/architecture.md, Conventions).

    ``rgb (B, 3, H, W)`` float in [0, 1]. ``depth (B, H, W)`` is the simulator's radial distance in metres
    for the same pixels; only the ``oracle`` backend (and accuracy evaluation) may look at it.
    """

    rgb: Tensor
    depth: Tensor | None = None

    def __post_init__(self) -> None:
        check_rgb(self.rgb)
        if self.depth is not None:
            b, _, h, w = self.rgb.shape
            if tuple(self.depth.shape) != (b, h, w):
                raise Fly360Error(f"panorama depth must be (B, H, W) = {(b, h, w)}, got {tuple(self.depth.shape)}")

    @property
    def batch_size(self) -> int:
        return int(self.rgb.shape[0])


class DepthBackend(Protocol):
    """RGB ERP panorama -> metric radial distance ``(B, H, W)`` at the panorama's resolution."""

    name: str

    def estimate(self, panorama: Panorama) -> Tensor: ...


def check_rgb(rgb: Tensor) -> None:
    """Refuse anything that is not a finite ``(B, 3, H, W)`` ERP batch in [0, 1] with W = 2 H."""
    if not isinstance(rgb, Tensor) or rgb.dim() != 4 or rgb.shape[1] != 3:
        shape = tuple(rgb.shape) if isinstance(rgb, Tensor) else type(rgb).__name__
        raise Fly360Error(f"panorama RGB must be a (B, 3, H, W) tensor, got {shape}")
    h, w = int(rgb.shape[2]), int(rgb.shape[3])
    if w != 2 * h:
        raise Fly360Error(f"an ERP panorama is twice as wide as high, got {h}x{w}")
    if not rgb.is_floating_point():
        raise Fly360Error(f"panorama RGB must be float in [0, 1], got {rgb.dtype} (divide uint8 images by 255)")
    if not bool(torch.isfinite(rgb).all()):
        raise Fly360Error("panorama RGB holds non-finite pixels (NaN or inf)")
    lo, hi = float(rgb.min()), float(rgb.max())
    if lo < -1e-3 or hi > 1.0 + 1e-3:
        raise Fly360Error(f"panorama RGB must be in [0, 1], got values in [{lo:.3g}, {hi:.3g}]")
