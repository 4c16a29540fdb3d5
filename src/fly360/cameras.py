"""Camera models and rigs: per-pixel ray directions, projection, and resampling between rigs.

Conventions (docs/architecture.md, Conventions):

* ERP: pixel (i, j) centre at ``lat = pi/2 - pi (i + 0.5) / H``, ``lon = pi - 2 pi (j + 0.5) / W``, direction
  ``(cos lat cos lon, cos lat sin lon, sin lat)`` in the body frame. Values are radial distance.
* Pinhole: optical axis +x of the view, image right = -y, image down = -z, square pixels, horizontal FoV.
  Values are planar depth along the optical axis.
* Fisheye: equidistant (image radius proportional to the angle from the optical axis); the image circle
  of the full FoV touches the shorter image side. Values are radial distance; pixels outside the image
  circle carry no measurement and hold 0 (see :meth:`Rig.valid_mask`).

Every view has a mounting attitude (roll, pitch, yaw in degrees, ``R = Rz Ry Rx``) that maps view-frame
vectors to body-frame vectors. One rig = an ordered tuple of views; all functions work for any rig.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor

from fly360.geometry import rpy_deg_matrix

Model = Literal["erp", "pinhole", "fisheye"]
RIG_NAMES = ("erp", "pinhole", "cube", "fisheye4", "dual-fisheye")


@dataclass(frozen=True)
class View:
    """One camera of a rig."""

    model: Model
    height: int
    width: int
    fov_deg: float = 360.0  # pinhole: horizontal FoV; fisheye: full FoV of the image circle; erp: unused
    mount_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if self.model not in ("erp", "pinhole", "fisheye"):
            raise ValueError(f"unknown camera model {self.model!r}; expected erp, pinhole or fisheye")
        if self.height < 1 or self.width < 1:
            raise ValueError(f"image size must be positive, got {self.height}x{self.width}")
        if self.model == "pinhole" and not 0.0 < self.fov_deg < 180.0:
            raise ValueError(f"pinhole FoV must be in (0, 180) degrees, got {self.fov_deg}")
        if self.model == "fisheye" and not 0.0 < self.fov_deg <= 360.0:
            raise ValueError(f"fisheye FoV must be in (0, 360] degrees, got {self.fov_deg}")

    @property
    def depth_kind(self) -> Literal["radial", "planar"]:
        return "planar" if self.model == "pinhole" else "radial"

    def rotation(self, dtype: torch.dtype = torch.float64) -> Tensor:
        """View-to-body rotation (3x3)."""
        return torch.as_tensor(rpy_deg_matrix(*self.mount_rpy_deg), dtype=dtype)

    @property
    def pinhole_focal(self) -> float:
        """Focal length in pixels (pinhole)."""
        return (self.width / 2) / math.tan(math.radians(self.fov_deg) / 2)

    @property
    def fisheye_focal(self) -> float:
        """Pixels per radian of angle from the optical axis (equidistant fisheye)."""
        return (min(self.height, self.width) / 2) / (math.radians(self.fov_deg) / 2)

    def local_directions(self, dtype: torch.dtype = torch.float64) -> Tensor:
        """Unit ray directions in the view frame, ``(H, W, 3)``."""
        h, w = self.height, self.width
        i = torch.arange(h, dtype=torch.float64)[:, None].expand(h, w)
        j = torch.arange(w, dtype=torch.float64)[None, :].expand(h, w)
        if self.model == "erp":
            lat, lon = erp_lat_lon(h, w)
            d = torch.stack([torch.cos(lat) * torch.cos(lon), torch.cos(lat) * torch.sin(lon), torch.sin(lat)], -1)
        else:
            du, dv = (j + 0.5) - w / 2, (i + 0.5) - h / 2
            if self.model == "pinhole":
                d = torch.stack([torch.full_like(du, self.pinhole_focal), -du, -dv], -1)
                d = d / torch.linalg.norm(d, dim=-1, keepdim=True)
            else:
                theta = torch.hypot(du, dv) / self.fisheye_focal
                phi = torch.atan2(dv, du)
                st = torch.sin(theta)
                d = torch.stack([torch.cos(theta), -st * torch.cos(phi), -st * torch.sin(phi)], -1)
        return d.to(dtype)

    def valid_mask(self) -> Tensor:
        """Pixels that see the scene (``False`` only outside a fisheye's image circle)."""
        if self.model != "fisheye":
            return torch.ones(self.height, self.width, dtype=torch.bool)
        h, w = self.height, self.width
        i = torch.arange(h, dtype=torch.float64)[:, None]
        j = torch.arange(w, dtype=torch.float64)[None, :]
        theta = torch.hypot((j + 0.5) - w / 2, (i + 0.5) - h / 2) / self.fisheye_focal
        return theta <= math.radians(self.fov_deg) / 2

    def project_local(self, d: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """View-frame unit directions ``(..., 3)`` -> continuous pixel coordinates (col, row), valid mask.

        Pixel centres sit at ``j + 0.5``; a coordinate is valid if it lies in ``[0, W) x [0, H)`` and, for
        fisheye, inside the image circle; for pinhole, in front of the camera.
        """
        x, y, z = d[..., 0], d[..., 1], d[..., 2]
        h, w = self.height, self.width
        if self.model == "erp":
            lat = torch.asin(z.clamp(-1.0, 1.0))
            lon = torch.atan2(y, x)
            col = torch.remainder((math.pi - lon) / (2 * math.pi) * w, w)
            row = (math.pi / 2 - lat) / math.pi * h
            return col, row, torch.ones_like(col, dtype=torch.bool)
        if self.model == "pinhole":
            safe_x = torch.where(x > 1e-9, x, torch.ones_like(x))
            col = w / 2 - self.pinhole_focal * y / safe_x
            row = h / 2 - self.pinhole_focal * z / safe_x
            valid = (x > 1e-9) & (col >= 0) & (col < w) & (row >= 0) & (row < h)
            return col, row, valid
        theta = torch.acos(x.clamp(-1.0, 1.0))
        phi = torch.atan2(-z, -y)
        r = theta * self.fisheye_focal
        col, row = w / 2 + r * torch.cos(phi), h / 2 + r * torch.sin(phi)
        valid = (theta <= math.radians(self.fov_deg) / 2) & (col >= 0) & (col < w) & (row >= 0) & (row < h)
        return col, row, valid


@dataclass(frozen=True)
class Rig:
    """An ordered set of views, rendered together ("faces-first" arrays: ``(V, H, W)``)."""

    name: str
    views: tuple[View, ...]

    @property
    def num_views(self) -> int:
        return len(self.views)

    @property
    def image_shape(self) -> tuple[int, int]:
        """``(H, W)`` shared by all views of the rig."""
        shapes = {(v.height, v.width) for v in self.views}
        if len(shapes) != 1:
            raise ValueError(f"rig {self.name!r} mixes view sizes {sorted(shapes)}")
        return next(iter(shapes))

    def directions(self, dtype: torch.dtype = torch.float32) -> Tensor:
        """Unit ray directions in the body frame, ``(V, H, W, 3)``."""
        return torch.stack([torch.einsum("ij,hwj->hwi", v.rotation(), v.local_directions()) for v in self.views]).to(
            dtype
        )

    def valid_mask(self) -> Tensor:
        """``(V, H, W)`` bool."""
        return torch.stack([v.valid_mask() for v in self.views])

    def radial_to_stored(self, dtype: torch.dtype = torch.float32) -> Tensor:
        """Factor turning radial distance into the stored depth value per pixel, ``(V, H, W)``.

        1 for radial views, ``cos(angle to optical axis)`` for pinhole (planar depth).
        """
        scales = []
        for v in self.views:
            if v.depth_kind == "planar":
                scales.append(v.local_directions()[..., 0])
            else:
                scales.append(torch.ones(v.height, v.width, dtype=torch.float64))
        return torch.stack(scales).to(dtype)

    def axes(self) -> Tensor:
        """Optical axis of every view in the body frame, ``(V, 3)``."""
        return torch.stack([v.rotation()[:, 0] for v in self.views]).float()


def erp_lat_lon(height: int, width: int, dtype: torch.dtype = torch.float64) -> tuple[Tensor, Tensor]:
    """Latitude and longitude of ERP pixel centres, each ``(H, W)``."""
    i = torch.arange(height, dtype=torch.float64)
    j = torch.arange(width, dtype=torch.float64)
    lat = (math.pi / 2 - math.pi * (i + 0.5) / height)[:, None].expand(height, width)
    lon = (math.pi - 2 * math.pi * (j + 0.5) / width)[None, :].expand(height, width)
    return lat.to(dtype), lon.to(dtype)


# --- rig constructors -----------------------------------------------------------------------------

CUBE_FACE_MOUNTS = {  # order: front, right, back, left, up, down
    "front": (0.0, 0.0, 0.0),
    "right": (0.0, 0.0, -90.0),
    "back": (0.0, 0.0, 180.0),
    "left": (0.0, 0.0, 90.0),
    "up": (0.0, -90.0, 0.0),
    "down": (0.0, 90.0, 0.0),
}
FISHEYE4_YAWS = (45.0, -45.0, 135.0, -135.0)  # OmniNxt-style layout


def erp_rig(height: int = 64, width: int = 128) -> Rig:
    return Rig("erp", (View("erp", height, width),))


def pinhole_rig(height: int, width: int, fov_deg: float = 90.0) -> Rig:
    return Rig("pinhole", (View("pinhole", height, width, fov_deg),))


def cube_rig(size: int) -> Rig:
    return Rig("cube", tuple(View("pinhole", size, size, 90.0, m) for m in CUBE_FACE_MOUNTS.values()))


def fisheye4_rig(size: int, fov_deg: float = 210.0) -> Rig:
    return Rig("fisheye4", tuple(View("fisheye", size, size, fov_deg, (0.0, 0.0, y)) for y in FISHEYE4_YAWS))


def dual_fisheye_rig(size: int, fov_deg: float = 200.0) -> Rig:
    """Two back-to-back fisheyes (front, back): the paper's real platform."""
    return Rig("dual-fisheye", tuple(View("fisheye", size, size, fov_deg, (0.0, 0.0, y)) for y in (0.0, 180.0)))


def make_rig(name: str, height: int, width: int | None = None, fov_deg: float | None = None) -> Rig:
    """Build a rig by name (the CLI's ``--rig``). Multi-view rigs use square ``height x height`` views."""
    width = height if width is None else width
    if name == "erp":
        return erp_rig(height, width)
    if name == "pinhole":
        return pinhole_rig(height, width, 90.0 if fov_deg is None else fov_deg)
    if name == "cube":
        return cube_rig(height)
    if name == "fisheye4":
        return fisheye4_rig(height, 210.0 if fov_deg is None else fov_deg)
    if name == "dual-fisheye":
        return dual_fisheye_rig(height, 200.0 if fov_deg is None else fov_deg)
    raise ValueError(f"unknown rig {name!r}; expected one of {', '.join(RIG_NAMES)}")


# --- resampling -----------------------------------------------------------------------------------


def resample(
    images: Tensor,
    src: Rig,
    dst: Rig,
    *,
    kind: Literal["depth", "color"] = "depth",
    mode: Literal["bilinear", "nearest"] = "bilinear",
    max_range: float | None = None,
) -> Tensor:
    """Resample images of rig ``src`` into rig ``dst`` (both mounted on the same body).

    ``images``: ``(B, V, H, W)`` depth or ``(B, V, C, H, W)`` colour, faces-first as rendered. For depth,
    planar values are turned into radial distance before sampling and back into the destination's
    convention after. Each destination ray is taken from the source view whose optical axis is closest to
    it among views that see it (ERP sees everything). Destination pixels no source view sees hold 0.
    With ``max_range`` (the renderer's), depth values at or beyond it mean "nothing hit" in every convention:
    they stay exactly ``max_range`` instead of being rescaled like a planar hit would be.
    Returns ``(B, V_dst, H_dst, W_dst)`` or ``(B, V_dst, C, H_dst, W_dst)``.
    """
    color = images.dim() == 5
    if images.dim() not in (4, 5) or images.shape[1] != src.num_views:
        raise ValueError(
            f"expected images of shape (B, {src.num_views}, [C,] H, W) for rig {src.name!r}, got {tuple(images.shape)}"
        )
    if tuple(images.shape[-2:]) != src.image_shape:
        raise ValueError(f"rig {src.name!r} has {src.image_shape} images, got {tuple(images.shape[-2:])}")
    x = images if color else images.unsqueeze(2)
    if kind == "depth":
        scale = src.radial_to_stored(x.dtype).to(x.device)[None, :, None]
        miss = x >= max_range if max_range is not None else None
        x = torch.where(scale > 0, x / scale.clamp_min(1e-6), torch.zeros_like(x))
        if miss is not None:
            x = torch.where(miss, torch.full_like(x, max_range), x)
    bsz, _, ch, hs, ws = x.shape
    out_views = []
    dst_dirs = dst.directions(torch.float64)
    dst_scale = dst.radial_to_stored(x.dtype).to(x.device)
    for vi, view in enumerate(dst.views):
        d = dst_dirs[vi]
        best_score = torch.full(d.shape[:2], -math.inf, dtype=torch.float64)
        acc = x.new_zeros(bsz, ch, view.height, view.width)
        for si, sview in enumerate(src.views):
            local = torch.einsum("ji,hwj->hwi", sview.rotation(), d)  # body -> view frame (R^T d)
            col, row, valid = sview.project_local(local)
            score = torch.full_like(col, 2.0) if sview.model == "erp" else local[..., 0]
            take = valid & (score > best_score)
            if not take.any():
                continue
            best_score = torch.where(take, score, best_score)
            sampled = _sample_view(x[:, si], col, row, wrap=sview.model == "erp", mode=mode)
            acc = torch.where(take.to(x.device)[None, None], sampled, acc)
        if kind == "depth":
            stored = acc * dst_scale[vi]
            acc = stored if max_range is None else torch.where(acc >= max_range, acc.clamp_max(max_range), stored)
        out_views.append(acc)
    out = torch.stack(out_views, 1)
    return out if color else out.squeeze(2)


def _sample_view(img: Tensor, col: Tensor, row: Tensor, *, wrap: bool, mode: str) -> Tensor:
    """Sample ``img`` ``(B, C, H, W)`` at continuous pixel coordinates ``(Hd, Wd)``."""
    bsz, _, h, w = img.shape
    if wrap:  # one wrapped column each side so bilinear taps cross the ERP seam
        img = torch.cat([img[..., -1:], img, img[..., :1]], -1)
        col = col + 1.0
        w = w + 2
    gx = 2.0 * col / w - 1.0
    gy = 2.0 * row / h - 1.0
    grid = torch.stack([gx, gy], -1).to(img.dtype).to(img.device)[None].expand(bsz, -1, -1, -1)
    return F.grid_sample(img, grid, mode=mode, padding_mode="border", align_corners=False)
