"""``oracle`` depth backend: the renderer's truth distance, optionally corrupted by a noise model.

Noise models (each frame drawn from the backend's own seeded generator, so runs repeat exactly):

* ``none``: truth as rendered.
* ``gaussian``: the paper's robustness study, ``D + eps`` with ``eps ~ N(0, (gamma * mean(D))^2)`` per pixel,
  ``mean(D)`` taken over each frame (every pixel, far ones included, as the paper's formula reads).
* ``realistic``: a stress test shaped like a learned monocular estimator's failure modes:
  a per-frame scale error ``exp(N(0, scale_sigma^2))`` (monocular scale is never exact), "flying pixels" at depth
  discontinuities (values drawn uniformly between the nearer and the farther side of the edge), blob-shaped
  holes (sky-like or textureless regions) that read as ``max_range`` ("nothing there", the dangerous failure),
  and relative noise ``N(0, (rel_sigma * D)^2)``.

All outputs are clamped to ``[0, max_range]``; nothing is normalised per frame.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

from fly360.errors import Fly360Error, require_number
from fly360.perception.base import DepthBackend, Panorama

NOISE_MODELS = ("none", "gaussian", "realistic")


class OracleBackend:
    """Truth depth (``panorama.depth``) through a noise model; see the module docstring."""

    name = "oracle"

    def __init__(
        self,
        noise: str = "none",
        *,
        gamma: float = 0.0,
        max_range: float = 30.0,
        seed: int = 0,
        scale_sigma: float = 0.05,
        rel_sigma: float = 0.02,
        edge_threshold: float = 0.1,
        edge_prob: float = 0.5,
        hole_fraction: float = 0.02,
        hole_size: int = 8,
    ) -> None:
        if noise not in NOISE_MODELS:
            raise Fly360Error(f"unknown oracle noise model {noise!r}; expected one of {', '.join(NOISE_MODELS)}")
        for label, value in (("gamma", gamma), ("scale_sigma", scale_sigma), ("rel_sigma", rel_sigma),
                             ("edge_threshold", edge_threshold)):  # fmt: skip
            require_number(value, f"oracle {label}")
        for label, value in (("edge_prob", edge_prob), ("hole_fraction", hole_fraction)):
            if not 0.0 <= value <= 1.0:
                raise Fly360Error(f"oracle {label} must be in [0, 1], got {value!r}")
        require_number(max_range, "oracle max_range (metres)", positive=True)
        if hole_size < 1:
            raise Fly360Error(f"oracle hole_size must be a positive number of pixels, got {hole_size!r}")
        self.noise, self.gamma, self.max_range = noise, float(gamma), float(max_range)
        self.scale_sigma, self.rel_sigma = float(scale_sigma), float(rel_sigma)
        self.edge_threshold, self.edge_prob = float(edge_threshold), float(edge_prob)
        self.hole_fraction, self.hole_size = float(hole_fraction), int(hole_size)
        self.seed(seed)

    def seed(self, seed: int) -> None:
        """Restart the noise stream (the same seed gives the same noise on the same frames)."""
        self.generator = torch.Generator().manual_seed(int(seed))

    def estimate(self, panorama: Panorama) -> Tensor:
        if panorama.depth is None:
            raise Fly360Error("the oracle backend needs the renderer's truth depth (Panorama.depth); got RGB only")
        depth = panorama.depth
        if not depth.is_floating_point() or not bool(torch.isfinite(depth).all()):
            raise Fly360Error("panorama depth must be finite floating-point metres (got NaN/inf or integers)")
        if self.noise == "gaussian":
            out = gaussian_noise(depth, self.gamma, self.generator)
        elif self.noise == "realistic":
            out = self._realistic(depth)
        else:
            out = depth.clone()
        return out.clamp(0.0, self.max_range)

    def _realistic(self, depth: Tensor) -> Tensor:
        b = depth.shape[0]
        g = self.generator
        scale = torch.exp(self.scale_sigma * _randn((b, 1, 1), g, depth))
        out = depth * scale
        lo, hi = local_min_max(out)
        edge = hi > lo * (1.0 + self.edge_threshold)
        flying = edge & (_rand(depth.shape, g, depth) < self.edge_prob)
        out = torch.where(flying, lo + (hi - lo) * _rand(depth.shape, g, depth), out)
        out = out * (1.0 + self.rel_sigma * _randn(depth.shape, g, depth))
        holes = blob_mask(depth.shape, self.hole_fraction, self.hole_size, g).to(depth.device)
        return torch.where(holes, torch.full_like(out, self.max_range), out)


class GaussianNoise:
    """Any backend's estimate through the paper's noise model (robustness studies on a learned backend)."""

    def __init__(self, inner: DepthBackend, gamma: float, seed: int = 0) -> None:
        require_number(gamma, "depth noise gamma")
        self.inner, self.gamma = inner, float(gamma)
        self.name = f"{inner.name}+noise"
        self.generator = torch.Generator().manual_seed(int(seed))
        shape = getattr(inner, "input_shape", None) or _config_shape(inner)
        if shape is not None:
            self.input_shape = shape

    def estimate(self, panorama: Panorama) -> Tensor:
        return gaussian_noise(self.inner.estimate(panorama), self.gamma, self.generator)


def _config_shape(backend: object) -> tuple[int, int] | None:
    config = getattr(backend, "config", None)
    if config is None or not hasattr(config, "height"):
        return None
    return int(config.height), int(config.width)


def gaussian_noise(depth: Tensor, gamma: float, generator: torch.Generator) -> Tensor:
    """``D + eps``, ``eps ~ N(0, (gamma * mean(D))^2)``, the mean over each frame of ``depth (B, H, W)``."""
    std = gamma * depth.mean(dim=tuple(range(1, depth.dim())), keepdim=True)
    return (depth + std * _randn(depth.shape, generator, depth)).clamp_min(0.0)


def local_min_max(depth: Tensor) -> tuple[Tensor, Tensor]:
    """3x3 neighbourhood min and max of ``(B, H, W)`` ERP maps (columns wrap around the seam, rows clamp).

    Separable shifted maxima (three columns, then three rows): far cheaper on CPU than a stride-1 pooling op."""
    x = torch.cat([depth[..., -1:], depth, depth[..., :1]], -1)
    lo = torch.minimum(torch.minimum(x[..., :-2], x[..., 1:-1]), x[..., 2:])
    hi = torch.maximum(torch.maximum(x[..., :-2], x[..., 1:-1]), x[..., 2:])

    def rows(y: Tensor, op) -> Tensor:  # noqa: ANN001
        y = torch.cat([y[:, :1], y, y[:, -1:]], 1)
        return op(op(y[:, :-2], y[:, 1:-1]), y[:, 2:])

    return rows(lo, torch.minimum), rows(hi, torch.maximum)


def blob_mask(shape: torch.Size | tuple[int, ...], fraction: float, size: int, generator: torch.Generator) -> Tensor:
    """Random blob-shaped holes covering about ``fraction`` of each ``(H, W)`` map, blobs about ``size`` px."""
    b, h, w = shape
    if fraction <= 0:
        return torch.zeros(b, h, w, dtype=torch.bool)
    ch, cw = max(1, math.ceil(h / size)), max(1, math.ceil(w / size))
    coarse = torch.rand((b, 1, ch, cw), generator=generator)
    smooth = F.interpolate(coarse, size=(h, w), mode="bilinear", align_corners=False).squeeze(1)
    # a per-frame quantile threshold keeps the covered share at `fraction` whatever the field's histogram
    k = min(h * w, max(1, round((1.0 - fraction) * h * w)))
    thresh = smooth.reshape(b, -1).kthvalue(k, dim=1).values.view(b, 1, 1)
    return smooth > thresh


def _randn(shape: tuple[int, ...] | torch.Size, generator: torch.Generator, like: Tensor) -> Tensor:
    return torch.randn(tuple(shape), generator=generator, dtype=like.dtype).to(like.device)


def _rand(shape: tuple[int, ...] | torch.Size, generator: torch.Generator, like: Tensor) -> Tensor:
    return torch.rand(tuple(shape), generator=generator, dtype=like.dtype).to(like.device)
