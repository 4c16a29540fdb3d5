"""Closed-form signed distance from points to every primitive of a :class:`SceneBatch`.

Negative inside a solid. Primitives: spheres, solid capped cylinders along x/y/z, boxes rotated by yaw
about world z, the ground (solid below ``ground_z``) and a ceiling (solid above ``ceiling_z``). Padding
slots are excluded through ``SceneBatch.masks()`` / ``has_ground`` / ``has_ceiling``.

Every primitive kind yields, per point and per primitive, the signed distance, the nearest surface point
and the outward unit normal at it, so that ``distance == (point - nearest) . normal`` holds everywhere
(outside: the normal points from the surface to the point; inside: it is the normal of the nearest face).
The simulator uses that identity to differentiate clearance with the nearest point held constant.

Two stages: a distance-only search over every primitive slot (a fused numba loop for CPU tensors,
vectorised torch on other devices; never differentiated), then the full closed form of the winning
primitive only, on ``(B, P)`` tensors, differentiable w.r.t. the points.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numba
import numpy as np
import torch
from torch import Tensor

from fly360.errors import Fly360Error
from fly360.scene.primitives import SceneBatch

_EPS = 1e-12


@dataclass(frozen=True)
class Nearest:
    """Nearest obstacle surface for each of ``(B, P)`` points."""

    distance: Tensor  # (B, P) signed, +inf where the environment has no obstacle at all
    point: Tensor  # (B, P, 3) nearest surface point (the query point where there is none)
    normal: Tensor  # (B, P, 3) outward unit normal at ``point`` (zero where there is none)
    velocity: Tensor  # (B, P, 3) world velocity of the nearest primitive (planes are static)


def _norm(x: Tensor) -> Tensor:
    """Euclidean norm over the last axis whose gradient stays finite at zero."""
    return torch.sqrt((x * x).sum(-1).clamp_min(_EPS))


def _sphere(q: Tensor, radius: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """``q``: point minus centre; returns the signed distance, nearest offset from the centre, normal."""
    r = _norm(q)
    normal = torch.where(r[..., None] > 1e-9, q / r[..., None], q.new_tensor([0.0, 0.0, 1.0]))
    return r - radius, normal * radius[..., None], normal


def _box(q: Tensor, half: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Axis-aligned box in its local frame (``q`` and ``half`` broadcast)."""
    d = q.abs() - half
    outside = (d > 0).any(-1)
    clamped = torch.maximum(torch.minimum(q, half), -half)
    gap = q - clamped
    gap_norm = _norm(gap)
    # Inside: leave through the face of least penetration (elementwise; small reductions are slow on CPU).
    dx, dy, dz = d.unbind(-1)
    deepest = torch.maximum(dx, torch.maximum(dy, dz))
    on_x = dx >= deepest
    on_y = ~on_x & (dy >= deepest)
    axis = torch.stack([on_x, on_y, ~on_x & ~on_y], -1).to(q.dtype)
    face = axis * torch.where(q >= 0, 1.0, -1.0).to(q.dtype)
    face_point = q * (1 - axis) + face * half
    dist = torch.where(outside, gap_norm, deepest)
    point = torch.where(outside[..., None], clamped, face_point)
    normal = torch.where(outside[..., None], gap / gap_norm[..., None], face)
    return dist, point, normal


def _cylinder(q: Tensor, radius: Tensor, half_length: Tensor, axis: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Capped cylinder along world axis ``axis`` (0, 1, 2); ``q`` is point minus centre, params broadcast."""
    e = torch.nn.functional.one_hot(axis, 3).to(q.dtype)
    a = (q * e).sum(-1)
    radial = q - a[..., None] * e
    rn = _norm(radial)
    unit = torch.where(rn[..., None] > 1e-9, radial / rn[..., None], torch.roll(e, 1, dims=-1).expand_as(q))
    h, r = half_length, radius
    d_rad, d_ax = rn - r, a.abs() - h
    sign_a = torch.where(a >= 0, 1.0, -1.0).to(q.dtype)
    outside = (d_rad > 0) | (d_ax > 0)
    # Outside: clamp radius and axial coordinate onto the solid.
    clamped = torch.minimum(rn, r)[..., None] * unit + torch.maximum(torch.minimum(a, h), -h)[..., None] * e
    gap = q - clamped
    gap_norm = _norm(gap)
    # Inside: leave through the mantle or through the nearer cap, whichever is closer.
    through_mantle = d_rad >= d_ax
    in_point = torch.where(
        through_mantle[..., None], r[..., None] * unit + a[..., None] * e, radial + (sign_a * h)[..., None] * e
    )
    in_normal = torch.where(through_mantle[..., None], unit, sign_a[..., None] * e)
    dist = torch.where(outside, gap_norm, torch.maximum(d_rad, d_ax))
    point = torch.where(outside[..., None], clamped, in_point)
    normal = torch.where(outside[..., None], gap / gap_norm[..., None], in_normal)
    return dist, point, normal


def _yaw_rotate(v: Tensor, c: Tensor, s: Tensor) -> Tensor:
    """Rotate ``(..., 3)`` vectors about z by the angle with cosine ``c`` and sine ``s``."""
    return torch.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1], v[..., 2]], -1)


def _check(points: Tensor, scenes: SceneBatch) -> None:
    if not isinstance(points, Tensor) or points.dim() != 3 or points.shape[-1] != 3:
        raise Fly360Error(f"points must be a (B, P, 3) tensor, got {getattr(points, 'shape', type(points))}")
    if points.shape[0] != scenes.batch_size:
        raise Fly360Error(f"points have batch {points.shape[0]} but the scene batch has {scenes.batch_size} scenes")


def _caster(like: Tensor) -> Callable[[Tensor], Tensor]:
    """A function casting scene tensors to the dtype and device of ``like``."""

    def f(x: Tensor) -> Tensor:
        return x.to(device=like.device, dtype=like.dtype)

    return f


def _signed_distances(p: Tensor, scenes: SceneBatch, tau: Tensor | None) -> Tensor:
    """Signed distance ``(B, P, N)`` to every primitive slot (distance-only formulas, for the search).

    Slot order: spheres, cylinders, boxes, ground, ceiling; invalid slots hold ``+inf``.
    """
    f = _caster(p)
    p = p[:, :, None, :]  # (B, P, 1, 3)

    def rel(c: Tensor, v: Tensor) -> Tensor:  # point minus centre at each point's time, (B, P, N, 3)
        c = f(c)[:, None]
        return p - (c if tau is None else c + f(v)[:, None] * tau[..., None, None])

    q = rel(scenes.sphere_center, scenes.sphere_velocity)
    d_s = torch.linalg.vector_norm(q, dim=-1) - f(scenes.sphere_radius)[:, None]

    q = rel(scenes.cylinder_center, scenes.cylinder_velocity)
    axis = scenes.cylinder_axis.to(p.device)[:, None, :, None].expand(*q.shape[:-1], 1)
    a = q.gather(-1, axis)[..., 0]
    rn = torch.sqrt(((q * q).sum(-1) - a * a).clamp_min(0.0))
    d_rad = rn - f(scenes.cylinder_radius)[:, None]
    d_ax = a.abs() - f(scenes.cylinder_half_length)[:, None]
    d_c = torch.hypot(d_rad.clamp_min(0.0), d_ax.clamp_min(0.0)) + torch.maximum(d_rad, d_ax).clamp_max(0.0)

    q = rel(scenes.box_center, scenes.box_velocity)
    yaw = f(scenes.box_yaw)[:, None]
    cos, sin = torch.cos(yaw), torch.sin(yaw)
    d = (
        torch.stack(
            [(cos * q[..., 0] + sin * q[..., 1]).abs(), (cos * q[..., 1] - sin * q[..., 0]).abs(), q[..., 2].abs()], -1
        )
        - f(scenes.box_half_extents)[:, None]
    )
    d_b = torch.linalg.vector_norm(d.clamp_min(0.0), dim=-1) + d.amax(-1).clamp_max(0.0)

    pz = p[..., 2]
    d_g = pz - f(scenes.ground_z)[:, None, None]
    d_k = f(scenes.ceiling_z)[:, None, None] - pz
    dist = torch.cat([d_s, d_c, d_b, d_g, d_k], -1)
    m_s, m_c, m_b = scenes.masks()
    valid = torch.cat([m_s, m_c, m_b, scenes.has_ground[:, None], scenes.has_ceiling[:, None]], 1).to(p.device)
    return dist.masked_fill(~valid[:, None, :], float("inf"))


def _search_points(
    pts, tau, sc, sr, sv, ns, cc, cr, ch, ca, cv, nc, bc, bh, bcos, bsin, bv, nb, gz, hg, cz, hc, out_d, out_i
):
    """CPU search: for every point the minimum signed distance over valid slots and its slot index."""
    n_b, n_p = pts.shape[0], pts.shape[1]
    ws, wc, wb = sr.shape[1], cr.shape[1], bh.shape[1]
    for flat in numba.prange(n_b * n_p):
        b, j = flat // n_p, flat % n_p
        x, y, z, t = pts[b, j, 0], pts[b, j, 1], pts[b, j, 2], tau[b, j]
        best, arg = np.inf, 0
        for n in range(ns[b]):
            qx = x - sc[b, n, 0] - sv[b, n, 0] * t
            qy = y - sc[b, n, 1] - sv[b, n, 1] * t
            qz = z - sc[b, n, 2] - sv[b, n, 2] * t
            d = np.sqrt(qx * qx + qy * qy + qz * qz) - sr[b, n]
            if d < best:
                best, arg = d, n
        for n in range(nc[b]):
            qx = x - cc[b, n, 0] - cv[b, n, 0] * t
            qy = y - cc[b, n, 1] - cv[b, n, 1] * t
            qz = z - cc[b, n, 2] - cv[b, n, 2] * t
            k = ca[b, n]
            a = qx if k == 0 else (qy if k == 1 else qz)
            rn = np.sqrt(max(qx * qx + qy * qy + qz * qz - a * a, 0.0))
            d_rad, d_ax = rn - cr[b, n], abs(a) - ch[b, n]
            o_r, o_a = max(d_rad, 0.0), max(d_ax, 0.0)
            d = np.sqrt(o_r * o_r + o_a * o_a) + min(max(d_rad, d_ax), 0.0)
            if d < best:
                best, arg = d, ws + n
        for n in range(nb[b]):
            qx = x - bc[b, n, 0] - bv[b, n, 0] * t
            qy = y - bc[b, n, 1] - bv[b, n, 1] * t
            qz = z - bc[b, n, 2] - bv[b, n, 2] * t
            dx = abs(bcos[b, n] * qx + bsin[b, n] * qy) - bh[b, n, 0]
            dy = abs(bcos[b, n] * qy - bsin[b, n] * qx) - bh[b, n, 1]
            dz = abs(qz) - bh[b, n, 2]
            ox, oy, oz = max(dx, 0.0), max(dy, 0.0), max(dz, 0.0)
            d = np.sqrt(ox * ox + oy * oy + oz * oz) + min(max(dx, max(dy, dz)), 0.0)
            if d < best:
                best, arg = d, ws + wc + n
        if hg[b] and z - gz[b] < best:
            best, arg = z - gz[b], ws + wc + wb
        if hc[b] and cz[b] - z < best:
            best, arg = cz[b] - z, ws + wc + wb + 1
        out_d[b, j] = best
        out_i[b, j] = arg


# Parallel for big batches; serial for small ones, where waking worker threads costs more than the work.
_search_parallel = numba.njit(parallel=True, cache=True)(_search_points)
_search_serial = numba.njit(cache=True)(_search_points)
PARALLEL_MIN_POINTS = 1 << 16


def _search_cpu(points: Tensor, scenes: SceneBatch, tau: Tensor | None) -> tuple[Tensor, Tensor]:
    """Numba version of ``_signed_distances(...).min(-1)`` (same slot order, ``+inf`` where none)."""
    np_dtype = np.float64 if points.dtype == torch.float64 else np.float32

    def a(x: Tensor) -> np.ndarray:
        x = x.detach().cpu().numpy()
        return np.ascontiguousarray(x.astype(np_dtype, copy=False)) if x.dtype.kind == "f" else x

    pts = a(points)
    t = np.zeros(pts.shape[:2], np_dtype) if tau is None else a(tau)
    yaw = a(scenes.box_yaw)
    out_d = np.empty(pts.shape[:2], np_dtype)
    out_i = np.empty(pts.shape[:2], np.int64)
    kernel = _search_parallel if pts.shape[0] * pts.shape[1] >= PARALLEL_MIN_POINTS else _search_serial
    kernel(
        pts, t,
        a(scenes.sphere_center), a(scenes.sphere_radius), a(scenes.sphere_velocity), a(scenes.sphere_count),
        a(scenes.cylinder_center), a(scenes.cylinder_radius), a(scenes.cylinder_half_length),
        a(scenes.cylinder_axis), a(scenes.cylinder_velocity), a(scenes.cylinder_count),
        a(scenes.box_center), a(scenes.box_half_extents), np.cos(yaw), np.sin(yaw), a(scenes.box_velocity),
        a(scenes.box_count),
        a(scenes.ground_z), a(scenes.has_ground), a(scenes.ceiling_z), a(scenes.has_ceiling), out_d, out_i,
    )  # fmt: skip
    return torch.from_numpy(out_d).to(points.device), torch.from_numpy(out_i).to(points.device)


def _search(points: Tensor, scenes: SceneBatch, tau: Tensor | None, backend: str) -> tuple[Tensor, Tensor]:
    """``(distance, slot)`` ``(B, P)`` of the nearest slot; numba on CPU, torch elsewhere (or when asked)."""
    if backend == "auto":
        backend = "numba" if points.device.type == "cpu" else "torch"
    if backend == "numba":
        return _search_cpu(points, scenes, tau)
    if backend != "torch":
        raise Fly360Error(f"distance backend must be 'auto', 'numba' or 'torch', got {backend!r}")
    with torch.no_grad():
        return _signed_distances(points.detach(), scenes, tau).min(-1)


def nearest_obstacle(points: Tensor, scenes: SceneBatch, time: Tensor | None = None, backend: str = "auto") -> Nearest:
    """Nearest obstacle surface (over every valid primitive and the planes) for ``(B, P, 3)`` points.

    ``time`` (optional, ``(B, P)`` seconds) queries each point against the scene advanced by that time
    offset (moving primitives at ``center + velocity * time``), so sub-steps of one motion can be checked
    in one call. Two stages: a distance-only search over every primitive (not differentiated), then the
    closed-form distance, nearest point and normal of the winning primitive, differentiable w.r.t.
    ``points``. The simulator rebuilds its distance as ``(p - point) . normal`` with these held constant.
    The search runs as a fused numba kernel for CPU tensors and as vectorised torch otherwise
    (``backend`` "auto", "numba" or "torch").
    """
    _check(points, scenes)
    if time is not None and tuple(time.shape) != tuple(points.shape[:2]):
        raise Fly360Error(f"time must have shape {tuple(points.shape[:2])}, got {tuple(time.shape)}")
    f = _caster(points)
    tau = None if time is None else f(time)
    best, idx = _search(points, scenes, tau, backend)
    ns, nc, nb = scenes.sphere_radius.shape[1], scenes.cylinder_radius.shape[1], scenes.box_yaw.shape[1]

    slot = {"sphere": idx.clamp(0, ns - 1), "cylinder": (idx - ns).clamp(0, nc - 1),
            "box": (idx - ns - nc).clamp(0, nb - 1)}  # fmt: skip

    def pick(x: Tensor, kind: str) -> Tensor:
        """Parameters ``(B, P, ...)`` of the selected slot of one kind (clamped where another kind won)."""
        i = slot[kind]
        i = i.reshape(*i.shape, *([1] * (x.dim() - 2))).expand(*i.shape, *x.shape[2:])
        return (f(x) if x.is_floating_point() else x.to(points.device)).gather(1, i)

    def at_time(c: Tensor, v: Tensor) -> Tensor:
        return c if tau is None else c + v * tau[..., None]

    v_s = pick(scenes.sphere_velocity, "sphere")
    v_c = pick(scenes.cylinder_velocity, "cylinder")
    v_b = pick(scenes.box_velocity, "box")
    sc = at_time(pick(scenes.sphere_center, "sphere"), v_s)
    d_s, o_s, n_s = _sphere(points - sc, pick(scenes.sphere_radius, "sphere"))
    cc = at_time(pick(scenes.cylinder_center, "cylinder"), v_c)
    d_c, o_c, n_c = _cylinder(
        points - cc,
        pick(scenes.cylinder_radius, "cylinder"),
        pick(scenes.cylinder_half_length, "cylinder"),
        pick(scenes.cylinder_axis, "cylinder"),
    )
    bc = at_time(pick(scenes.box_center, "box"), v_b)
    yaw = pick(scenes.box_yaw, "box")
    cos, sin = torch.cos(yaw), torch.sin(yaw)
    d_b, o_b, n_b = _box(_yaw_rotate(points - bc, cos, -sin), pick(scenes.box_half_extents, "box"))
    pz = points[..., 2]
    gz = f(scenes.ground_z)[:, None].expand_as(pz)
    cz = f(scenes.ceiling_z)[:, None].expand_as(pz)
    up = points.new_tensor([0.0, 0.0, 1.0]).expand_as(points)
    k = ns + nc

    kind = (idx >= ns).long() + (idx >= ns + nc).long() + (idx >= k + nb).long() + (idx >= k + nb + 1).long()
    zero3 = torch.zeros_like(points)
    distance = torch.stack([d_s, d_c, d_b, pz - gz, cz - pz], -1).gather(-1, kind[..., None])[..., 0]
    point = _select(kind, [o_s + sc, o_c + cc, _yaw_rotate(o_b, cos, sin) + bc,
                           torch.stack([points[..., 0], points[..., 1], gz], -1),
                           torch.stack([points[..., 0], points[..., 1], cz], -1)])  # fmt: skip
    normal = _select(kind, [n_s, n_c, _yaw_rotate(n_b, cos, sin), up, -up])
    velocity = _select(kind, [v_s, v_c, v_b, zero3, zero3])
    found = torch.isfinite(best)
    f3 = found[..., None]
    return Nearest(
        distance=torch.where(found, distance, best),
        point=torch.where(f3, point, points),
        normal=torch.where(f3, normal, zero3),
        velocity=torch.where(f3, velocity, zero3),
    )


def _select(kind: Tensor, options: list[Tensor]) -> Tensor:
    """Per point ``(B, P, 3)``: ``options[kind]``."""
    return torch.stack(options, -2).gather(-2, kind[..., None, None].expand(*kind.shape, 1, 3))[..., 0, :]


def signed_distance(points: Tensor, scenes: SceneBatch, time: Tensor | None = None, backend: str = "auto") -> Tensor:
    """Signed distance ``(B, P)`` from ``(B, P, 3)`` points to the nearest obstacle (negative inside).

    Differentiable w.r.t. ``points`` (see :func:`nearest_obstacle`); without gradients it runs only the
    distance-only search.
    """
    if points.requires_grad and torch.is_grad_enabled():
        return nearest_obstacle(points, scenes, time, backend).distance
    _check(points, scenes)
    if time is not None and tuple(time.shape) != tuple(points.shape[:2]):
        raise Fly360Error(f"time must have shape {tuple(points.shape[:2])}, got {tuple(time.shape)}")
    return _search(points, scenes, None if time is None else time.to(points), backend)[0]
