"""Simulator RGB-D panoramas for training panodepth, drawn on the fly from the ``train`` world generator.

Only ``generate("train", ...)`` worlds are used: the benchmark's evaluation worlds (park, forest, urban,
factory) never reach training. Per panorama:

* a fresh ``train`` world (random layout kind and density);
* with probability ``recolor`` every surface (primitives, ground, ceiling) gets a random material from the
  whole table, so colour and texture do not give away an object's kind or size;
* a camera at a random free point (at least ``clearance`` from every surface, rejection-sampled with
  :func:`fly360.scene.distance.nearest_obstacle`) at a random height, with random yaw and a tilted body
  (roll and pitch ~ N(0, ``tilt_deg``), clipped at twice that), as the drone's ERP is body-fixed;
* photometric randomisation after rendering, standing in for lighting and sensor changes the renderer does
  not model (its sun and sky are fixed): per-image exposure, per-channel white balance, gamma, contrast
  and Gaussian pixel noise.

Everything random comes from the ``numpy`` generator passed in, so a batch is a pure function of its seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import torch
from torch import Tensor

from fly360.cameras import erp_rig
from fly360.geometry import rpy_to_matrix
from fly360.render import render
from fly360.scene.distance import nearest_obstacle
from fly360.scene.generators import generate
from fly360.scene.materials import NAMES
from fly360.scene.primitives import SceneBatch

CANDIDATES = 16  # camera positions tried per panorama


@dataclass(frozen=True)
class DataConfig:
    height: int = 64
    width: int = 128
    max_range: float = 30.0  # renderer range; misses read this distance
    density: tuple[float, float] = (0.4, 1.3)  # world density, uniform
    heights: tuple[float, float] = (0.6, 3.5)  # camera height above the ground (m): the flight band, uniform
    clearance: float = 0.35  # m from every surface
    tilt_deg: float = 12.0  # std of roll and pitch
    recolor: float = 0.5  # share of worlds with every material redrawn
    exposure: tuple[float, float] = (0.6, 1.4)
    white_balance: float = 0.15  # per-channel gain in 1 +- this
    gamma: tuple[float, float] = (0.75, 1.35)
    contrast: tuple[float, float] = (0.75, 1.25)
    noise: tuple[float, float] = (0.0, 0.03)  # std of the pixel noise, uniform per image


def _recolor(batch: SceneBatch, rng: np.random.Generator, share: float) -> SceneBatch:
    """Redraw every material id of the environments picked with probability ``share``."""
    b = batch.batch_size
    pick = torch.from_numpy(rng.random(b) < share)
    n_mat = len(NAMES)
    changes = {}
    for name in ("sphere_material", "cylinder_material", "box_material", "ground_material", "ceiling_material"):
        old = getattr(batch, name)
        new = torch.from_numpy(rng.integers(0, n_mat, size=tuple(old.shape))).to(old.dtype)
        mask = pick.view(-1, *([1] * (old.dim() - 1)))
        changes[name] = torch.where(mask, new, old)
    return replace(batch, **changes)


def _camera_positions(batch: SceneBatch, bounds: np.ndarray, rng: np.random.Generator, cfg: DataConfig) -> Tensor:
    """One free camera position per environment (the farthest-from-surfaces candidate if none is free)."""
    b = batch.batch_size
    lo_xy, hi_xy = bounds[:, [0, 2]] + 0.5, bounds[:, [1, 3]] - 0.5
    xy = lo_xy[:, None] + rng.random((b, CANDIDATES, 2)) * (hi_xy - lo_xy)[:, None]
    ground = batch.ground_z.numpy().astype(np.float64)
    top = np.where(batch.has_ceiling.numpy(), batch.ceiling_z.numpy() - cfg.clearance, np.inf)
    z = ground[:, None] + rng.uniform(*cfg.heights, size=(b, CANDIDATES))
    z = np.minimum(z, np.maximum(top[:, None], ground[:, None] + cfg.clearance))
    cand = torch.from_numpy(np.concatenate([xy, z[..., None]], -1).astype(np.float32))
    with torch.no_grad():
        dist = nearest_obstacle(cand, batch).distance  # (B, K)
    free = dist >= cfg.clearance
    score = torch.where(free, -torch.arange(CANDIDATES, dtype=torch.float32)[None].expand(b, -1) + 1e6, dist)
    return cand[torch.arange(b), score.argmax(1)]


def _photometric(rgb: Tensor, rng: np.random.Generator, cfg: DataConfig) -> Tensor:
    """Per-image exposure, white balance, gamma, contrast and noise; result clamped to [0, 1]."""
    b = rgb.shape[0]

    def u(lo: float, hi: float, *shape: int) -> Tensor:
        return torch.from_numpy(rng.uniform(lo, hi, size=(b, *shape)).astype(np.float32))

    x = rgb * u(*cfg.exposure, 1, 1, 1) * u(1 - cfg.white_balance, 1 + cfg.white_balance, 3, 1, 1)
    x = x.clamp(0.0, 1.0) ** u(*cfg.gamma, 1, 1, 1)
    mean = x.mean(dim=(1, 2, 3), keepdim=True)
    x = mean + (x - mean) * u(*cfg.contrast, 1, 1, 1)
    seed = int(rng.integers(0, 2**31))
    noise = torch.randn(x.shape, generator=torch.Generator().manual_seed(seed))
    x = x + noise * u(*cfg.noise, 1, 1, 1)
    return x.clamp(0.0, 1.0)


def sample_batch(cfg: DataConfig, rng: np.random.Generator, n: int) -> tuple[Tensor, Tensor]:
    """``n`` panoramas: RGB ``(n, 3, H, W)`` in [0, 1] and radial distance ``(n, H, W)`` metres."""
    seeds = rng.integers(0, 2**31, size=n)
    densities = rng.uniform(*cfg.density, size=n)
    scenes = [generate("train", int(s), float(d), spawn_count=0) for s, d in zip(seeds, densities, strict=True)]
    batch = _recolor(SceneBatch.from_scenes(scenes), rng, cfg.recolor)
    bounds = np.array([s.bounds for s in scenes], dtype=np.float64)
    position = _camera_positions(batch, bounds, rng, cfg)
    tilt = np.clip(rng.normal(0.0, math.radians(cfg.tilt_deg), size=(n, 2)), -2 * math.radians(cfg.tilt_deg),
                   2 * math.radians(cfg.tilt_deg))  # fmt: skip
    yaw = rng.uniform(-math.pi, math.pi, size=(n, 1))
    rotation = rpy_to_matrix(torch.from_numpy(np.concatenate([tilt, yaw], 1)).float())
    out = render(batch, erp_rig(cfg.height, cfg.width), position, rotation, cfg.max_range, rgb=True)
    rgb = out.rgb[:, 0].permute(0, 3, 1, 2).contiguous()
    return _photometric(rgb, rng, cfg), out.depth[:, 0]
