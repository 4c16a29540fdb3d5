"""What every render backend shares: per-rig lookup tables and the hit-id encoding.

Hit ids (one ``int32`` per pixel, the same in every backend) name what a ray hit first:
``HIT_NONE`` (nothing within max range), ``HIT_GROUND``, ``HIT_CEILING``, then ``PRIM_OFFSET + n`` for the
n-th primitive of the batch's padded arrays in the order spheres, cylinders, boxes. The RGB shader decodes
them, so a backend only has to find distances and ids.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import torch

from fly360.cameras import Rig

HIT_NONE = -1
HIT_GROUND = 0
HIT_CEILING = 1
PRIM_OFFSET = 2

MODEL_CODES = {"erp": 0, "pinhole": 1, "fisheye": 2}


@dataclass(frozen=True)
class RigTables:
    """Per-rig constants, computed once per rig and reused for every frame.

    ``dirs``: unit ray directions in each view's own frame ``(V, H*W, 3)`` float32 (the same table drives
    both backends, so they cast identical rays). ``mounts``: view-to-body rotations ``(V, 3, 3)``.
    ``scale``: radial distance -> stored value per pixel ``(V, H*W)``, 0 outside a fisheye's image circle.
    ``models``/``params``: the camera model per view and its footprint constants (pinhole: focal length in
    pixels and the largest angle of any pixel from the axis; fisheye: pixels per radian and half the FoV;
    all: the angle one pixel spans, about).
    Cached per rig and shared: treat the arrays as read-only.
    """

    height: int
    width: int
    dirs: np.ndarray
    dirs_soa: np.ndarray  # (V, 3, H*W): the same, one contiguous array per component
    mounts: np.ndarray
    scale: np.ndarray
    needs_scale: np.ndarray
    models: np.ndarray
    params: np.ndarray
    valid: np.ndarray  # (V, H*W) bool
    rows: np.ndarray  # (2, H): sine and cosine of the ERP latitude of each row


@lru_cache(maxsize=32)
def rig_tables(rig: Rig) -> RigTables:
    h, w = rig.image_shape
    nv = rig.num_views
    dirs = np.stack([v.local_directions(torch.float64).reshape(-1, 3).numpy() for v in rig.views])
    mounts = np.stack([v.rotation(torch.float64).numpy() for v in rig.views])
    valid = rig.valid_mask().reshape(nv, -1).numpy()
    scale = rig.radial_to_stored(torch.float64).reshape(nv, -1).numpy() * valid
    models = np.array([MODEL_CODES[v.model] for v in rig.views], np.int64)
    params = np.zeros((nv, 3), np.float64)
    for k, v in enumerate(rig.views):
        if v.model == "pinhole":
            params[k] = v.pinhole_focal, math.atan(math.hypot(w / 2, h / 2) / v.pinhole_focal), 1 / v.pinhole_focal
        elif v.model == "fisheye":
            params[k] = v.fisheye_focal, math.radians(v.fov_deg) / 2, 1 / v.fisheye_focal
        else:
            params[k, 2] = math.pi / h
    needs_scale = np.array([v.model != "erp" for v in rig.views])
    dirs32 = dirs.astype(np.float32)
    soa = np.ascontiguousarray(dirs32.transpose(0, 2, 1))
    lat = math.pi / 2 - math.pi * (np.arange(h) + 0.5) / h
    rows = np.stack([np.sin(lat), np.cos(lat)])
    return RigTables(h, w, dirs32, soa, mounts, scale.astype(np.float32), needs_scale, models, params, valid, rows)
