"""Area-correct downsampling of a high-resolution ERP distance map to the policy's size, keeping thin obstacles.

Both maps are ERP over the same sphere, so a low-resolution pixel covers *exactly* a ``kh x kw`` block of
high-resolution pixels (``kh = H / h``, ``kw = W / w``): pooling over that block is area-correct by construction,
whereas bilinear or nearest resampling reads a few samples near the block centre and misses anything thinner
than the block (a 5 cm pole at 5 m spans about a tenth of a 64x128 pixel). Two poolings:

* ``min``: the nearest surface anywhere in the block (what collision avoidance needs; one flying pixel from an
  estimator also shows up, which ``quantile`` is for).
* ``quantile``: a robust minimum, the ``q``-quantile of the block's distances weighted by each pixel's solid
  angle (``cos(latitude)``), so a single outlier cannot set the block while an obstacle covering a share
  ``>= q`` of the block's area still does.

Values ``<= 0`` (no measurement: outside a fisheye's circle, a hole flagged with zero confidence) are left
out of the pool; a block with no measurement at all stays 0. Nothing is normalised per frame.
"""

from __future__ import annotations

import math
from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor

from fly360.cameras import erp_lat_lon
from fly360.errors import Fly360Error

Pool = Literal["min", "quantile"]
POOLS = ("min", "quantile")


def downsample_depth(
    depth: Tensor, height: int = 64, width: int = 128, *, pool: Pool = "min", q: float = 0.05
) -> Tensor:
    """``depth (B, H, W)`` metres -> ``(B, height, width)``, ``H`` and ``W`` multiples of the target size."""
    if not isinstance(depth, Tensor) or depth.dim() != 3:
        got = tuple(depth.shape) if isinstance(depth, Tensor) else type(depth).__name__
        raise Fly360Error(f"downsample: depth must be a (B, H, W) ERP distance map, got {got}")
    if not depth.is_floating_point() or not bool(torch.isfinite(depth).all()):
        raise Fly360Error("downsample: depth must be finite floating-point metres (got NaN/inf or integers)")
    b, hh, ww = depth.shape
    if height < 1 or width < 1 or hh % height or ww % width:
        raise Fly360Error(
            f"downsample: {hh}x{ww} does not divide into {height}x{width} blocks; render or estimate depth at a "
            f"multiple of the target size (e.g. {height * max(1, round(hh / height))}x"
            f"{width * max(1, round(ww / width))})"
        )
    if pool not in POOLS:
        raise Fly360Error(f"downsample: pool must be one of {', '.join(POOLS)}, got {pool!r}")
    if not 0.0 <= q <= 1.0 or not math.isfinite(q):
        raise Fly360Error(f"downsample: quantile q must be in [0, 1], got {q!r}")
    kh, kw = hh // height, ww // width
    if kh == 1 and kw == 1:
        return depth.clone()
    valid = depth > 0
    if pool == "min":
        big = torch.finfo(depth.dtype).max
        x = torch.where(valid, depth, torch.full_like(depth, big))
        out = -F.max_pool2d(-x.unsqueeze(1), (kh, kw)).squeeze(1)
        return torch.where(out >= big, torch.zeros_like(out), out)
    return _weighted_quantile(depth, valid, kh, kw, height, width, q)


def _weighted_quantile(depth: Tensor, valid: Tensor, kh: int, kw: int, h: int, w: int, q: float) -> Tensor:
    b = depth.shape[0]
    lat, _ = erp_lat_lon(depth.shape[1], depth.shape[2])
    area = torch.cos(lat).to(depth.dtype).to(depth.device).expand_as(depth)
    area = torch.where(valid, area, torch.zeros_like(area))

    def blocks(x: Tensor) -> Tensor:  # (B, H, W) -> (B, h, w, kh * kw)
        return x.reshape(b, h, kh, w, kw).permute(0, 1, 3, 2, 4).reshape(b, h, w, kh * kw)

    vals, wts = blocks(torch.where(valid, depth, torch.full_like(depth, math.inf))), blocks(area)
    vals, order = torch.sort(vals, dim=-1)
    wts = torch.gather(wts, -1, order)
    total = wts.sum(-1, keepdim=True)
    cum = torch.cumsum(wts, -1)
    # the first sorted value whose cumulative area reaches q of the block's measured area
    last = (blocks(valid.to(torch.int64)).sum(-1, keepdim=True) - 1).clamp_min(0)  # unmeasured sort last
    idx = torch.minimum((cum < q * total * (1 - 1e-6)).sum(-1, keepdim=True), last)
    out = torch.gather(vals, -1, idx).squeeze(-1)
    return torch.where(total.squeeze(-1) > 0, out, torch.zeros_like(out))
