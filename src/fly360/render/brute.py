"""Torch backend: every ray against every primitive, chunked over rays and fully vectorised.

It runs wherever the scene tensors live (CUDA included) and is the brute-force reference the CPU
rasteriser is tested against. Same conventions as :mod:`fly360.render.cpu`: camera-relative float32
geometry, stable root formulas, distance 0 from inside a solid, hit ids per :mod:`fly360.render.common`.
"""

from __future__ import annotations

import torch
from torch import Tensor

from fly360.render.common import HIT_NONE, RigTables
from fly360.scene.primitives import SceneBatch

_INF = float("inf")
_CHUNK_ELEMENTS = 1 << 22  # ray x primitive pairs per chunk


def world_directions(tables: RigTables, rotation: Tensor) -> Tensor:
    """Unit ray directions in the world frame ``(B, V, H*W, 3)`` for body-to-world ``rotation (B, 3, 3)``."""
    dirs = torch.from_numpy(tables.dirs).to(rotation.device, rotation.dtype)
    m = rotation[:, None] @ torch.from_numpy(tables.mounts).to(rotation.device, rotation.dtype)[None]
    return torch.einsum("bvij,vpj->bvpi", m, dirs)


def _spheres(d: Tensor, c: Tensor, r: Tensor) -> Tensor:
    """``d (B, P, 3)``, camera-relative centres ``c (B, N, 3)`` -> distances ``(B, P, N)``."""
    cc = ((c * c).sum(-1) - r * r)[:, None]
    b = d @ c.transpose(1, 2)
    disc = b * b - cc
    t = cc / (b + disc.clamp_min(0).sqrt())
    t = torch.where((b > 0) & (disc >= 0), t, _INF)
    return torch.where(cc <= 0, 0.0, t)


def _cylinders(d: Tensor, c: Tensor, r: Tensor, hl: Tensor, axis: Tensor) -> Tensor:
    u = torch.nn.functional.one_hot(axis, 3).to(d.dtype)  # (B, N, 3)
    w = -c
    wp = (w * u).sum(-1)[:, None]
    w2perp = ((w * w).sum(-1)[:, None] - wp * wp).clamp_min(0)
    r2, hl = (r * r)[:, None], hl[:, None]
    cq = w2perp - r2
    dp = d @ u.transpose(1, 2)
    bq = d @ w.transpose(1, 2) - dp * wp
    a = 1 - dp * dp
    disc = bq * bq - a * cq
    t_side = cq / (-bq + disc.clamp_min(0).sqrt())
    side_ok = (cq > 0) & (bq < 0) & (disc >= 0) & ((wp + t_side * dp).abs() <= hl)
    t_side = torch.where(side_ok, t_side, _INF)
    plane = torch.where(wp > 0, hl, -hl)
    t_cap = (plane - wp) / torch.where(dp == 0, 1e-30, dp)
    cap_ok = (wp.abs() > hl) & (dp != 0) & (t_cap > 0) & (w2perp + 2 * t_cap * bq + t_cap * t_cap * a <= r2)
    t = torch.minimum(t_side, torch.where(cap_ok, t_cap, _INF))
    return torch.where((cq <= 0) & (wp.abs() <= hl), 0.0, t)


def _boxes(d: Tensor, c: Tensor, half: Tensor, yaw: Tensor) -> Tensor:
    cy, sy = torch.cos(yaw), torch.sin(yaw)
    zero, one = torch.zeros_like(cy), torch.ones_like(cy)
    axes = torch.stack(
        [torch.stack([cy, sy, zero], -1), torch.stack([-sy, cy, zero], -1), torch.stack([zero, zero, one], -1)], -2
    )  # (B, N, 3 axes, 3)
    o = -(axes @ c[..., None])[..., 0][:, None]  # (B, 1, N, 3): (origin - centre) . axis
    dk = torch.einsum("bpi,bnki->bpnk", d, axes)
    dk = torch.where(dk.abs() < 1e-12, 1e-12, dk)
    h = half[:, None]
    t1, t2 = (-h - o) / dk, (h - o) / dk
    tnear = torch.minimum(t1, t2).amax(-1)
    tfar = torch.maximum(t1, t2).amin(-1)
    return torch.where((tnear <= tfar) & (tfar > 0), tnear.clamp_min(0), _INF)


def _planes(d: Tensor, height: Tensor, present: Tensor, sign: float) -> Tensor:
    """Ground (``sign=-1``, ``height`` = camera above it) or ceiling (``sign=+1``, below it): ``(B, P, 1)``."""
    dz = sign * d[..., 2]
    h = height[:, None]
    t = torch.where(dz > 0, h / torch.where(dz > 0, dz, 1.0), _INF)
    t = torch.where(h <= 0, 0.0, t)
    return torch.where(present[:, None], t, _INF)[..., None]


def render_torch(
    scenes: SceneBatch,
    tables: RigTables,
    position: Tensor,
    rotation: Tensor,
    max_range: float,
    want_id: bool,
) -> tuple[Tensor, Tensor | None]:
    """Stored depth ``(B, V, H*W)`` float32 and, if ``want_id``, hit ids ``(B, V, H*W)`` int32."""
    dev, f32 = scenes.device, torch.float32
    position, rotation = position.to(dev, f32), rotation.to(dev, f32)
    bsz, nv = position.shape[0], tables.dirs.shape[0]
    dirs = world_directions(tables, rotation).reshape(bsz, -1, 3)
    rel = position[:, None]
    ms, mc, mb = scenes.masks()
    sc, cc, bc = scenes.sphere_center - rel, scenes.cylinder_center - rel, scenes.box_center - rel
    hg = position[:, 2] - scenes.ground_z
    hc = scenes.ceiling_z - position[:, 2]
    width = ms.shape[1] + mc.shape[1] + 3 * mb.shape[1] + 2
    chunk = max(1, _CHUNK_ELEMENTS // (bsz * width))
    depth, ids = [], []
    for s in range(0, dirs.shape[1], chunk):
        d = dirs[:, s : s + chunk]
        cand = torch.cat(
            [
                _planes(d, hg, scenes.has_ground, -1.0),
                _planes(d, hc, scenes.has_ceiling, 1.0),
                torch.where(ms[:, None], _spheres(d, sc, scenes.sphere_radius), _INF),
                torch.where(
                    mc[:, None],
                    _cylinders(d, cc, scenes.cylinder_radius, scenes.cylinder_half_length, scenes.cylinder_axis),
                    _INF,
                ),
                torch.where(mb[:, None], _boxes(d, bc, scenes.box_half_extents, scenes.box_yaw), _INF),
            ],
            -1,
        )
        t, idx = cand.min(-1)
        miss = t >= max_range
        depth.append(torch.where(miss, max_range, t))
        ids.append(torch.where(miss, HIT_NONE, idx).to(torch.int32))
    radial = torch.cat(depth, 1).reshape(bsz, nv, -1)
    scale = torch.from_numpy(tables.scale).to(dev)
    out = torch.where((radial < max_range) | (scale == 0), radial * scale, max_range)  # misses keep max range
    return out, (torch.cat(ids, 1).reshape(bsz, nv, -1) if want_id else None)
