"""RGB shading from a backend's (distance, hit id) buffers, in torch so both backends share it.

Per pixel: the hit point and its surface normal are rebuilt from the hit id, the material's albedo is
modulated by procedural value noise (two octaves of 2-D lattice noise; strength per material),
and lit by a sun (Lambert) plus a sky/ground hemisphere ambient, with distance haze. Misses show a sky
gradient with a sun glow; below the horizon the ground keeps going past the max range (it is infinite), so
the horizon looks right even though the depth there reads max range.
"""

from __future__ import annotations

import torch
from torch import Tensor

from fly360.render.common import HIT_CEILING, HIT_GROUND, HIT_NONE, PRIM_OFFSET, RigTables
from fly360.scene.materials import albedo_table, texture_table
from fly360.scene.primitives import SceneBatch

SUN = (0.45, 0.30, 0.84)  # direction toward the sun (world), about 57 degrees up
SUN_COLOR = (1.0, 0.96, 0.88)
SKY_ZENITH = (0.30, 0.50, 0.85)
SKY_HORIZON = (0.75, 0.83, 0.92)
HAZE_DISTANCE = 150.0  # metres for haze to reach 1 - 1/e


_NOISE_SIZE = 256
_NOISE = torch.rand(_NOISE_SIZE, _NOISE_SIZE, generator=torch.Generator().manual_seed(360))  # lattice values


def value_noise(u: Tensor, v: Tensor) -> Tensor:
    """Smooth 2-D value noise in [0, 1] at ``(u, v)`` (unit lattice, periodic every 256 units)."""
    table = _NOISE.to(u.device)
    fu, fv = torch.floor(u), torch.floor(v)
    su, sv = u - fu, v - fv
    su, sv = su * su * (3 - 2 * su), sv * sv * (3 - 2 * sv)
    i = fu.to(torch.int64) % _NOISE_SIZE
    j = fv.to(torch.int64) % _NOISE_SIZE
    i1, j1 = (i + 1) % _NOISE_SIZE, (j + 1) % _NOISE_SIZE
    top = table[i, j] * (1 - su) + table[i1, j] * su
    bottom = table[i, j1] * (1 - su) + table[i1, j1] * su
    return top * (1 - sv) + bottom * sv


def _gather(x: Tensor, idx: Tensor) -> Tensor:
    """``x (B, N, ...)`` gathered per pixel by ``idx (B, P)`` -> ``(B, P, ...)``."""
    trail = x.shape[2:]
    src = x.reshape(x.shape[0], x.shape[1], -1)
    out = torch.gather(src, 1, idx[..., None].expand(-1, -1, src.shape[2]))
    return out.reshape(*idx.shape, *trail)


def shade(
    scenes: SceneBatch,
    tables: RigTables,
    dirs: Tensor,
    position: Tensor,
    radial: Tensor,
    ids: Tensor,
) -> Tensor:
    """Colour ``(B, V, P, 3)`` in [0, 1] from world ray directions ``dirs (B, V, P, 3)``, radial distance and
    hit ids ``(B, V, P)``; pixels outside a fisheye's image circle are black."""
    dev = dirs.device
    bsz, nv, npix, _ = dirs.shape
    d = dirs.reshape(bsz, -1, 3)
    t = radial.reshape(bsz, -1).to(dev, torch.float32)
    hid = ids.reshape(bsz, -1).to(dev, torch.int64)
    pos = position.to(dev, torch.float32)
    ns, nc = scenes.sphere_radius.shape[1], scenes.cylinder_radius.shape[1]
    nb = scenes.box_yaw.shape[1]
    dz = d[..., 2]

    # misses below the horizon: the (infinite) ground beyond max range
    hg = (pos[:, 2] - scenes.ground_z)[:, None]
    far_ground = (hid == HIT_NONE) & scenes.has_ground[:, None] & (dz < 0) & (hg > 0)
    t = torch.where(far_ground, hg / torch.where(dz < 0, -dz, 1.0), t)
    hid = torch.where(far_ground, HIT_GROUND, hid)
    x = pos[:, None] + t[..., None] * d

    k = hid - PRIM_OFFSET
    is_s = (k >= 0) & (k < ns)
    is_c = (k >= ns) & (k < ns + nc)
    is_b = k >= ns + nc
    zero = torch.zeros_like(x)
    up = torch.tensor([0.0, 0.0, 1.0], device=dev).expand_as(x)
    normal = torch.where((hid == HIT_GROUND)[..., None], up, zero)
    normal = torch.where((hid == HIT_CEILING)[..., None], -up, normal)
    material = torch.where(hid == HIT_GROUND, scenes.ground_material[:, None], 0)
    material = torch.where(hid == HIT_CEILING, scenes.ceiling_material[:, None], material)

    si = k.clamp(0, ns - 1)
    n_s = x - _gather(scenes.sphere_center, si)
    normal = torch.where(is_s[..., None], n_s, normal)
    material = torch.where(is_s, _gather(scenes.sphere_material, si), material)

    ci = (k - ns).clamp(0, nc - 1)
    rel = x - _gather(scenes.cylinder_center, ci)
    axis = torch.nn.functional.one_hot(_gather(scenes.cylinder_axis, ci), 3).to(x.dtype)
    along = (rel * axis).sum(-1)
    radial_part = rel - along[..., None] * axis
    cap = (along.abs() - _gather(scenes.cylinder_half_length, ci)).abs() < (
        radial_part.norm(dim=-1) - _gather(scenes.cylinder_radius, ci)
    ).abs()
    n_c = torch.where(cap[..., None], axis * torch.sign(along)[..., None], radial_part)
    normal = torch.where(is_c[..., None], n_c, normal)
    material = torch.where(is_c, _gather(scenes.cylinder_material, ci), material)

    bi = (k - ns - nc).clamp(0, nb - 1)
    rel = x - _gather(scenes.box_center, bi)
    yaw = _gather(scenes.box_yaw, bi)
    cy, sy = torch.cos(yaw), torch.sin(yaw)
    local = torch.stack([cy * rel[..., 0] + sy * rel[..., 1], -sy * rel[..., 0] + cy * rel[..., 1], rel[..., 2]], -1)
    face = (local.abs() - _gather(scenes.box_half_extents, bi)).abs().argmin(-1)
    n_local = torch.nn.functional.one_hot(face, 3).to(x.dtype) * torch.sign(local)
    n_b = torch.stack(
        [cy * n_local[..., 0] - sy * n_local[..., 1], sy * n_local[..., 0] + cy * n_local[..., 1], n_local[..., 2]],
        -1,
    )
    normal = torch.where(is_b[..., None], n_b, normal)
    material = torch.where(is_b, _gather(scenes.box_material, bi), material)

    normal = normal / normal.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    facing = (normal * d).sum(-1, keepdim=True)
    normal = torch.where(facing > 0, -normal, normal)  # seen from inside / behind: light the side we see
    normal = torch.where((t <= 0)[..., None], -d, normal)  # camera inside a solid

    albedo = torch.from_numpy(albedo_table()).to(dev)[material]
    strength = torch.from_numpy(texture_table()).to(dev)[material]
    flat = (hid == HIT_GROUND) | (hid == HIT_CEILING)
    u = torch.where(flat, x[..., 0], x[..., 0] + 0.7 * x[..., 1])  # planes: their own (x, y); solids: wrapped
    v = torch.where(flat, x[..., 1], x[..., 2] + 0.3 * x[..., 1])
    tex = 0.6 * value_noise(u / 2.5, v / 2.5) + 0.4 * value_noise(u / 0.6 + 17.0, v / 0.6 + 5.0)
    albedo = albedo * (1 + strength * (2 * tex - 1))[..., None]

    sun = torch.tensor(SUN, device=dev)
    sun = sun / sun.norm()
    lambert = (normal @ sun).clamp_min(0)[..., None]
    ambient = (0.30 + 0.12 * normal[..., 2:3]) * torch.tensor(SKY_HORIZON, device=dev)
    color = albedo * (ambient + 0.75 * lambert * torch.tensor(SUN_COLOR, device=dev))

    sky_t = dz.clamp_min(0)[..., None] ** 0.6
    sky = torch.tensor(SKY_HORIZON, device=dev) * (1 - sky_t) + torch.tensor(SKY_ZENITH, device=dev) * sky_t
    sky = sky + 0.6 * (d @ sun).clamp_min(0)[..., None] ** 200
    haze = 1 - torch.exp(-t / HAZE_DISTANCE)[..., None]
    color = color * (1 - haze) + torch.tensor(SKY_HORIZON, device=dev) * haze
    color = torch.where((hid == HIT_NONE)[..., None], sky, color)
    color = color.clamp(0, 1).reshape(bsz, nv, npix, 3)
    valid = torch.from_numpy(tables.valid).to(dev)
    return torch.where(valid[None, :, :, None], color, 0.0)
