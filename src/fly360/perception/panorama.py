"""Stitching a multi-camera rig into one ERP panorama (RGB and depth), batched torch.

A :class:`Stitcher` works out once, for its source rig and ERP size, which source pixel every ERP pixel reads
(each ray from the view whose optical axis is closest among the views that see it, as in
:func:`fly360.cameras.resample`) and keeps that as one ``grid_sample`` grid into an *atlas*: the source views
stacked vertically, each with a one-pixel border (replicated, or wrapped for an ERP view) so bilinear taps never
bleed across views. Each call is then one ``grid_sample`` for the whole batch. :func:`stitcher` caches
stitchers per ``(rig, height)``, so per-frame code can call it freely.

Typical rigs: two back-to-back fisheyes (the paper's platform, ``dual_fisheye_rig``), six cube faces
(AirSim-style simulators, ``cube_rig``).
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor

from fly360.cameras import Rig, erp_rig
from fly360.errors import Fly360Error, require_number

Mode = Literal["bilinear", "nearest"]


class Stitcher:
    """Source rig -> ``height x 2 height`` ERP; see the module docstring."""

    def __init__(self, src: Rig, height: int) -> None:
        if not isinstance(src, Rig):
            raise Fly360Error(f"stitcher: source must be a fly360.cameras.Rig, got {type(src).__name__}")
        require_number(height, "stitcher: ERP height", positive=True, integer=True)
        try:
            hs, ws = src.image_shape
        except ValueError as exc:
            raise Fly360Error(f"stitcher: {exc}") from None
        self.src, self.height, self.width = src, height, 2 * height
        self.source_shape = (hs, ws)
        dirs = erp_rig(height, 2 * height).directions(torch.float64)[0]  # (H, W, 3)
        best = torch.full((height, 2 * height), -math.inf, dtype=torch.float64)
        view = torch.full((height, 2 * height), -1, dtype=torch.int64)
        col = torch.zeros_like(best)
        row = torch.zeros_like(best)
        for si, sview in enumerate(src.views):
            local = torch.einsum("ji,hwj->hwi", sview.rotation(), dirs)  # body -> view frame
            c, r, valid = sview.project_local(local)
            score = torch.full_like(c, 2.0) if sview.model == "erp" else local[..., 0]
            take = valid & (score > best)
            best = torch.where(take, score, best)
            view = torch.where(take, si, view)
            col, row = torch.where(take, c, col), torch.where(take, r, row)
        self.covered = view >= 0  # (H, W); every ray for the dual-fisheye (FoV > 180) and cube rigs
        # atlas coordinates: view si occupies rows [si (hs + 2), (si + 1)(hs + 2)), one border pixel each side
        acol = col + 1.0
        arow = row + 1.0 + view.clamp_min(0) * (hs + 2)
        gx = 2.0 * acol / (ws + 2) - 1.0
        gy = 2.0 * arow / (src.num_views * (hs + 2)) - 1.0
        self.grid = torch.stack([gx, gy], -1).float()[None]  # (1, H, W, 2)
        self.to_radial = 1.0 / src.radial_to_stored(torch.float64).clamp_min(1e-6)  # (V, hs, ws)
        self._wrap = [v.model == "erp" for v in src.views]
        self._on: dict[tuple[torch.device, torch.dtype], tuple[Tensor, Tensor, Tensor]] = {}

    def _tables(self, device: torch.device, dtype: torch.dtype) -> tuple[Tensor, Tensor, Tensor]:
        key = (device, dtype)
        if key not in self._on:
            self._on[key] = (self.grid.to(device, dtype), self.covered.to(device), self.to_radial.to(device, dtype))
        return self._on[key]

    def _check(self, images: Tensor, what: str, channels: int | None) -> None:
        v, (hs, ws) = self.src.num_views, self.source_shape
        shape = (v, hs, ws, channels) if channels else (v, hs, ws)
        layout = "(B, V, H, W, 3)" if channels else "(B, V, H, W)"
        if not isinstance(images, Tensor) or tuple(images.shape[1:]) != shape or images.dim() != len(shape) + 1:
            got = tuple(images.shape) if isinstance(images, Tensor) else type(images).__name__
            raise Fly360Error(
                f"stitcher: {what} of rig {self.src.name!r} must be {layout} = (B, {', '.join(map(str, shape))}), "
                f"got {got}"
            )
        if not images.is_floating_point() or not bool(torch.isfinite(images).all()):
            raise Fly360Error(f"stitcher: {what} must be finite floating-point values (got NaN/inf or integers)")

    def _sample(self, x: Tensor, mode: Mode) -> Tensor:
        """``x (B, V, C, hs, ws)`` -> ``(B, C, H, W)``; uncovered pixels hold 0."""
        if mode not in ("bilinear", "nearest"):
            raise Fly360Error(f"stitcher: mode must be 'bilinear' or 'nearest', got {mode!r}")
        b, v, c, hs, ws = x.shape
        grid, covered, _ = self._tables(x.device, x.dtype)
        flat = x.reshape(b * v, c, hs, ws)
        padded = F.pad(flat, (0, 0, 1, 1), mode="replicate")
        if any(self._wrap):  # ERP source views wrap around their seam; other views replicate their border
            wrapped = torch.cat([padded[..., -1:], padded, padded[..., :1]], -1)
            clamped = F.pad(padded, (1, 1, 0, 0), mode="replicate")
            wrap = torch.tensor(self._wrap, device=x.device).repeat(b)[:, None, None, None]
            padded = torch.where(wrap, wrapped, clamped)
        else:
            padded = F.pad(padded, (1, 1, 0, 0), mode="replicate")
        atlas = padded.reshape(b, v, c, hs + 2, ws + 2).permute(0, 2, 1, 3, 4).reshape(b, c, v * (hs + 2), ws + 2)
        out = F.grid_sample(atlas, grid.expand(b, -1, -1, -1), mode=mode, padding_mode="border", align_corners=False)
        return torch.where(covered, out, torch.zeros((), dtype=out.dtype, device=out.device))

    def rgb(self, images: Tensor, mode: Mode = "bilinear") -> Tensor:
        """Rendered colour ``(B, V, H, W, 3)`` (the renderer's layout) -> ERP ``(B, 3, H, W)``."""
        self._check(images, "RGB images", 3)
        return self._sample(images.permute(0, 1, 4, 2, 3), mode)

    def depth(self, depth: Tensor, *, max_range: float | None = None, mode: Mode = "nearest") -> Tensor:
        """Rendered depth ``(B, V, H, W)`` (planar for pinhole views) -> ERP radial distance ``(B, H, W)``.

        ``nearest`` by default: bilinear taps across an object's silhouette would invent distances between the
        object and what lies behind it. With ``max_range``, values at or beyond it ("nothing hit") stay exactly
        ``max_range`` rather than being rescaled like a planar hit.
        """
        self._check(depth, "depth maps", None)
        _, _, to_radial = self._tables(depth.device, depth.dtype)
        radial = depth * to_radial
        if max_range is not None:
            radial = torch.where(depth >= max_range, torch.full_like(depth, max_range), radial)
        out = self._sample(radial.unsqueeze(2), mode)[:, 0]
        return out if max_range is None else out.clamp_max(max_range)


@lru_cache(maxsize=32)
def stitcher(src: Rig, height: int) -> Stitcher:
    """The cached :class:`Stitcher` of ``src`` into a ``height x 2 height`` ERP (grids computed once)."""
    return Stitcher(src, height)


def stitch_rgb(images: Tensor, src: Rig, height: int, mode: Mode = "bilinear") -> Tensor:
    """``(B, V, H, W, 3)`` colour of rig ``src`` -> ERP ``(B, 3, height, 2 height)``."""
    return stitcher(src, height).rgb(images, mode)


def stitch_depth(
    depth: Tensor, src: Rig, height: int, *, max_range: float | None = None, mode: Mode = "nearest"
) -> Tensor:
    """``(B, V, H, W)`` depth of rig ``src`` -> ERP radial distance ``(B, height, 2 height)``."""
    return stitcher(src, height).depth(depth, max_range=max_range, mode=mode)
