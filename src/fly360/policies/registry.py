"""Every policy network by name: ``build(name, **overrides)``, ``REGISTRY``, ``list_policies()``.

Each factory's keyword arguments are the overrides it accepts (recorded in checkpoints). Input sizes:

* ``fly360`` / ``fly360-planar``: ERP 1x64x128 (the paper's table).
* ``fly360-joint``: RGB ERP 3x64x128 through the panodepth network into ``fly360``.
* ``zhang2025-cnn``: one forward 90-degree pinhole 48x64 image, max-pooled by 4 to 12x16 inside the network
  (the lineage renders 48x64 and pools to the nearest obstacle per 4x4 block), convs without padding.
* ``vit-lstm`` / ``vit-fc``: forward 90-degree pinhole 60x90 (the paper resizes to it; we render it directly).
* ``cube6``: six 90-degree 64x64 faces; ``fisheye4``: four 64x64 equidistant 210-degree fisheyes; both stacked
  as channels, zero "same" padding. ``pool`` max-pools every view like ``fly360``'s (the CPU presets).
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from fly360.errors import Fly360Error
from fly360.policies.base import InputSpec, Policy
from fly360.policies.convgru import ConvGRUPolicy, LayerDef, Padding
from fly360.policies.joint import build_joint
from fly360.policies.mixtransformer import ViTPolicy

FLY360_LAYERS: list[LayerDef] = [
    ("sphere", 32, 3, 2),
    ("sphere", 64, 3, 2),
    ("conv", 64, 3, 1),
    ("conv", 64, 2, 2),
    ("conv", 128, 3, 1),
    ("conv", 128, 3, 1),
]
FORWARD_LAYERS: list[LayerDef] = [("conv", 32, 2, 2), ("conv", 64, 3, 1), ("conv", 128, 3, 1)]
MULTIVIEW_LAYERS: list[LayerDef] = [
    ("conv", 256, 3, 2),
    ("conv", 128, 3, 1),
    ("conv", 128, 3, 2),
    ("conv", 128, 3, 1),
    ("conv", 128, 3, 2),
    ("conv", 256, 3, 1),
]


def fly360(
    height: int = 64, width: int = 128, padding: Padding = "sphere", hidden: int = 256, pool: int = 1,
    motion_lag: int = 0,
) -> Policy:  # fmt: skip
    """Paper's Fly360 table: 2 SphereConv + 4 conv, projections to 256, GRUCell 256, Linear 6.

    ``pool > 1`` max-pools the encoded ERP (nearest obstacle per block) before the encoder: the CPU training
    preset renders 64x128 and runs the network at 16x32, so small obstacles are not lost between pixel centres.
    ``motion_lag > 0`` adds the depth's change over that many steps as a second input channel (not in the
    paper; :mod:`fly360.policies.convgru`).
    """
    return ConvGRUPolicy(InputSpec("erp", height, width, 1), FLY360_LAYERS, hidden, padding, pool, motion_lag)


def fly360_planar(
    height: int = 64, width: int = 128, padding: Padding = "sphere", hidden: int = 256, pool: int = 1
) -> Policy:
    """SphereConv ablation: the same network with ordinary convs (circular longitude padding)."""
    layers = [("conv", *layer[1:]) for layer in FLY360_LAYERS]
    return ConvGRUPolicy(InputSpec("erp", height, width, 1), layers, hidden, padding, pool)


def fly360_joint(
    height: int = 64,
    width: int = 128,
    padding: Padding = "sphere",
    hidden: int = 256,
    pool: int = 1,
    depth_channels: tuple[int, ...] = (16, 24, 32, 48, 64),
    depth_init: str = "",
    recompute: int = 1,
) -> Policy:
    """Joint depth-policy ablation: RGB ERP -> panodepth network -> Fly360 (see :mod:`fly360.policies.joint`).

    ``depth_channels``: the depth U-Net's widths; ``depth_init``: a panodepth checkpoint directory (or
    ``"shipped"`` for ``weights/panodepth``) to start the depth part from, ``""`` for random; ``recompute``:
    1 recomputes the depth network's activations in the backward pass (memory), 0 stores them.
    """
    return build_joint(height, width, padding, hidden, pool, depth_channels, depth_init, recompute, FLY360_LAYERS)


def zhang2025_cnn(
    height: int = 48,
    width: int = 64,
    fov_deg: float = 90.0,
    pool: int = 4,
    padding: Padding = "none",
    hidden: int = 192,
) -> Policy:
    """Forward-view ConvNet-GRU baseline of the differentiable-physics lineage."""
    return ConvGRUPolicy(InputSpec("pinhole", height, width, 1, fov_deg), FORWARD_LAYERS, hidden, padding, pool)


def vit_lstm(height: int = 60, width: int = 90, fov_deg: float = 90.0) -> Policy:
    return ViTPolicy(InputSpec("pinhole", height, width, 1, fov_deg), head="lstm")


def vit_fc(height: int = 60, width: int = 90, fov_deg: float = 90.0) -> Policy:
    return ViTPolicy(InputSpec("pinhole", height, width, 1, fov_deg), head="fc")


def cube6(size: int = 64, padding: Padding = "zeros", hidden: int = 384, pool: int = 1) -> Policy:
    return ConvGRUPolicy(InputSpec("cube", size, size, 6, 90.0), MULTIVIEW_LAYERS, hidden, padding, pool)


def fisheye4(
    size: int = 64, fov_deg: float = 210.0, padding: Padding = "zeros", hidden: int = 384, pool: int = 1
) -> Policy:
    return ConvGRUPolicy(InputSpec("fisheye4", size, size, 4, fov_deg), MULTIVIEW_LAYERS, hidden, padding, pool)


@dataclass(frozen=True)
class Entry:
    factory: Callable[..., Policy]
    description: str


REGISTRY: dict[str, Entry] = {
    "fly360": Entry(fly360, "Fly360 SphereConv-GRU on the 360-degree ERP panorama"),
    "fly360-planar": Entry(fly360_planar, "Fly360 with planar convs + circular longitude padding (ablation)"),
    "fly360-joint": Entry(fly360_joint, "joint depth-policy ablation: RGB ERP -> panodepth -> Fly360, end to end"),
    "zhang2025-cnn": Entry(zhang2025_cnn, "forward-view ConvNet-GRU baseline (one 90-degree depth image)"),
    "vit-lstm": Entry(vit_lstm, "forward-view MixTransformer encoder + 3-layer LSTM"),
    "vit-fc": Entry(vit_fc, "forward-view MixTransformer encoder + MLP head (no memory)"),
    "cube6": Entry(cube6, "multi-view ConvNet-GRU on six 90-degree cube faces"),
    "fisheye4": Entry(fisheye4, "multi-view ConvNet-GRU on four fisheyes (OmniNxt layout)"),
}


def list_policies() -> list[str]:
    return list(REGISTRY)


def build(name: str, **overrides: Any) -> Policy:
    """Build a fresh network by registry name; ``overrides`` are the factory's keyword arguments."""
    entry = REGISTRY.get(name)
    if entry is None:
        raise Fly360Error(f"unknown policy {name!r}; expected one of {', '.join(REGISTRY)}")
    params = inspect.signature(entry.factory).parameters
    unknown = sorted(set(overrides) - set(params))
    if unknown:
        raise Fly360Error(f"policy {name!r} has no option {', '.join(unknown)}; options: {', '.join(params)}")
    for key, value in overrides.items():
        default = params[key].default
        if isinstance(default, int | float) and (isinstance(value, bool) or not isinstance(value, int | float)):
            raise Fly360Error(f"policy {name!r}: option {key} must be a number, got {value!r}")
        if isinstance(default, int) and not isinstance(default, bool) and not isinstance(value, int):
            raise Fly360Error(f"policy {name!r}: option {key} must be an integer, got {value!r}")
        if isinstance(default, str) and not isinstance(value, str):
            raise Fly360Error(f"policy {name!r}: option {key} must be a string, got {value!r}")
    try:
        model = entry.factory(**overrides)
    except (ValueError, RuntimeError) as exc:  # e.g. an input size the layers cannot take
        if isinstance(exc, Fly360Error):
            raise Fly360Error(f"policy {name!r}: {exc}") from None
        raise Fly360Error(f"policy {name!r} cannot be built with {overrides}: {exc}") from None
    model.name, model.overrides = name, dict(overrides)
    return model


def describe(name: str) -> dict[str, Any]:
    """Name, rig, input shape and parameter count of a default-built network (for ``fly360 policies``)."""
    model = build(name)
    return {
        "name": name,
        "description": REGISTRY[name].description,
        "input": model.spec.to_dict(),
        "depth_shape": list(model.spec.depth_shape),
        "obs_dim": 10,
        "action_dim": 6,
        "state_shapes": [list(s) for s in model.state_shapes()],
        "parameters": model.num_parameters(),
    }
