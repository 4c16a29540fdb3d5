"""Scene primitives (docs/architecture.md, Scene files) and the padded batch every backend consumes.

``Scene`` is the editable, file-shaped description of one world (lists of small dataclasses).
``SceneBatch`` packs B scenes into padded torch tensors: the renderer (numba reads them as numpy views,
zero copy on CPU), the torch renderer and the simulator's clearance all consume this one type.
Padding entries sit far away with zero size and are excluded by the ``*_count`` fields / masks.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace

import numpy as np
import torch
from torch import Tensor

from fly360.scene.materials import material_id

AXES = ("x", "y", "z")
PAD_POSITION = 1.0e5  # where padding primitives live (far outside any world)

Vec3 = tuple[float, float, float]


@dataclass
class Sphere:
    center: Vec3
    radius: float
    material: str = "grey"
    velocity: Vec3 = (0.0, 0.0, 0.0)


@dataclass
class Cylinder:
    """Solid capped cylinder along a world axis."""

    center: Vec3
    radius: float
    half_length: float
    axis: str = "z"
    material: str = "grey"
    velocity: Vec3 = (0.0, 0.0, 0.0)


@dataclass
class Box:
    """Box rotated by ``yaw`` (radians) about world z."""

    center: Vec3
    half_extents: Vec3
    yaw: float = 0.0
    material: str = "grey"
    velocity: Vec3 = (0.0, 0.0, 0.0)


@dataclass
class Plane:
    """Horizontal plane: the ground (solid below) or a ceiling (solid above)."""

    z: float
    material: str = "grey"


@dataclass
class Scene:
    name: str = "scene"
    ground: Plane | None = field(default_factory=lambda: Plane(0.0, "grass"))
    ceiling: Plane | None = None
    spheres: list[Sphere] = field(default_factory=list)
    cylinders: list[Cylinder] = field(default_factory=list)
    boxes: list[Box] = field(default_factory=list)
    # Optional extras (not required by the file contract): world extent and known-free start points.
    bounds: tuple[float, float, float, float] | None = None  # xmin, xmax, ymin, ymax
    spawn_points: list[Vec3] = field(default_factory=list)

    @property
    def num_primitives(self) -> int:
        return len(self.spheres) + len(self.cylinders) + len(self.boxes)


@dataclass(frozen=True)
class SceneBatch:
    """B scenes as padded tensors (float32 geometry, int64 materials / axes)."""

    sphere_center: Tensor  # (B, Ns, 3)
    sphere_radius: Tensor  # (B, Ns)
    sphere_velocity: Tensor  # (B, Ns, 3)
    sphere_material: Tensor  # (B, Ns)
    sphere_count: Tensor  # (B,)
    cylinder_center: Tensor  # (B, Nc, 3)
    cylinder_radius: Tensor  # (B, Nc)
    cylinder_half_length: Tensor  # (B, Nc)
    cylinder_axis: Tensor  # (B, Nc) 0=x 1=y 2=z
    cylinder_velocity: Tensor  # (B, Nc, 3)
    cylinder_material: Tensor  # (B, Nc)
    cylinder_count: Tensor  # (B,)
    box_center: Tensor  # (B, Nb, 3)
    box_half_extents: Tensor  # (B, Nb, 3)
    box_yaw: Tensor  # (B, Nb)
    box_velocity: Tensor  # (B, Nb, 3)
    box_material: Tensor  # (B, Nb)
    box_count: Tensor  # (B,)
    ground_z: Tensor  # (B,)
    has_ground: Tensor  # (B,) bool
    ground_material: Tensor  # (B,)
    ceiling_z: Tensor  # (B,)
    has_ceiling: Tensor  # (B,) bool
    ceiling_material: Tensor  # (B,)

    @property
    def batch_size(self) -> int:
        return self.ground_z.shape[0]

    @property
    def device(self) -> torch.device:
        return self.ground_z.device

    def masks(self) -> tuple[Tensor, Tensor, Tensor]:
        """Validity masks ``(B, Ns)``, ``(B, Nc)``, ``(B, Nb)``."""

        def mask(n: int, count: Tensor) -> Tensor:
            return torch.arange(n, device=count.device)[None, :] < count[:, None]

        return (
            mask(self.sphere_radius.shape[1], self.sphere_count),
            mask(self.cylinder_radius.shape[1], self.cylinder_count),
            mask(self.box_yaw.shape[1], self.box_count),
        )

    def to(self, device: torch.device | str) -> SceneBatch:
        return SceneBatch(**{f.name: getattr(self, f.name).to(device) for f in fields(self)})

    def moved(self, dt: float | Tensor) -> SceneBatch:
        """Every primitive advanced by ``velocity * dt`` (``dt`` scalar or ``(B,)``)."""
        dt = torch.as_tensor(dt, dtype=self.sphere_center.dtype, device=self.device)
        dt = dt.reshape(-1, 1, 1) if dt.dim() == 1 else dt
        return replace(
            self,
            sphere_center=self.sphere_center + self.sphere_velocity * dt,
            cylinder_center=self.cylinder_center + self.cylinder_velocity * dt,
            box_center=self.box_center + self.box_velocity * dt,
        )

    def index(self, idx: Tensor | slice | list[int]) -> SceneBatch:
        """Sub-batch (environments selected along dim 0)."""
        return SceneBatch(**{f.name: getattr(self, f.name)[idx] for f in fields(self)})

    @staticmethod
    def from_scenes(scenes: list[Scene], device: torch.device | str = "cpu") -> SceneBatch:
        """Pack scenes (at least one primitive slot of each kind is always allocated)."""
        if not scenes:
            raise ValueError("SceneBatch.from_scenes needs at least one scene")
        b = len(scenes)
        ns = max(1, max(len(s.spheres) for s in scenes))
        nc = max(1, max(len(s.cylinders) for s in scenes))
        nb = max(1, max(len(s.boxes) for s in scenes))
        f32 = np.float32
        sc = np.full((b, ns, 3), PAD_POSITION, f32)
        sr, sv, sm = np.zeros((b, ns), f32), np.zeros((b, ns, 3), f32), np.zeros((b, ns), np.int64)
        cc = np.full((b, nc, 3), PAD_POSITION, f32)
        cr, ch, ca = np.zeros((b, nc), f32), np.zeros((b, nc), f32), np.full((b, nc), 2, np.int64)
        cv, cm = np.zeros((b, nc, 3), f32), np.zeros((b, nc), np.int64)
        bc = np.full((b, nb, 3), PAD_POSITION, f32)
        bh, by = np.zeros((b, nb, 3), f32), np.zeros((b, nb), f32)
        bv, bm = np.zeros((b, nb, 3), f32), np.zeros((b, nb), np.int64)
        gz, hg, gm = np.zeros(b, f32), np.zeros(b, bool), np.zeros(b, np.int64)
        cz, hc, cmat = np.full(b, PAD_POSITION, f32), np.zeros(b, bool), np.zeros(b, np.int64)
        for k, s in enumerate(scenes):
            for n, p in enumerate(s.spheres):
                sc[k, n], sr[k, n], sv[k, n], sm[k, n] = p.center, p.radius, p.velocity, material_id(p.material)
            for n, p in enumerate(s.cylinders):
                cc[k, n], cr[k, n], ch[k, n] = p.center, p.radius, p.half_length
                ca[k, n], cv[k, n], cm[k, n] = AXES.index(p.axis), p.velocity, material_id(p.material)
            for n, p in enumerate(s.boxes):
                bc[k, n], bh[k, n], by[k, n] = p.center, p.half_extents, p.yaw
                bv[k, n], bm[k, n] = p.velocity, material_id(p.material)
            if s.ground is not None:
                gz[k], hg[k], gm[k] = s.ground.z, True, material_id(s.ground.material)
            else:
                gz[k] = -PAD_POSITION
            if s.ceiling is not None:
                cz[k], hc[k], cmat[k] = s.ceiling.z, True, material_id(s.ceiling.material)

        def t(a: np.ndarray) -> Tensor:
            return torch.from_numpy(a).to(device)

        counts = [
            np.array([len(getattr(s, kind)) for s in scenes], np.int64) for kind in ("spheres", "cylinders", "boxes")
        ]
        return SceneBatch(
            t(sc), t(sr), t(sv), t(sm), t(counts[0]),
            t(cc), t(cr), t(ch), t(ca), t(cv), t(cm), t(counts[1]),
            t(bc), t(bh), t(by), t(bv), t(bm), t(counts[2]),
            t(gz), t(hg), t(gm), t(cz), t(hc), t(cmat),
        )  # fmt: skip
