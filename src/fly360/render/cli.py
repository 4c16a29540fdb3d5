"""``fly360 render SCENE.json``: depth (``.npy``, float32 metres) and optionally an RGB picture of one pose.

The ``.npy`` holds ``H x W`` for single-view rigs (erp, pinhole) and faces-first ``(V, H, W)`` for
multi-view rigs; the RGB picture of a multi-view rig shows its views side by side.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import torch

from fly360.cameras import RIG_NAMES, make_rig
from fly360.errors import Fly360Error
from fly360.flags import add_force, alias, finite_float, positive_float, positive_int
from fly360.geometry import rpy_to_matrix
from fly360.runs.folders import atomic_file, check_output


def tile_views(rgb: np.ndarray) -> np.ndarray:
    """``(V, H, W, 3)`` float in [0, 1] -> ``(H, V*W, 3)`` uint8, views left to right."""
    return (np.concatenate(list(rgb), axis=1) * 255.0 + 0.5).clip(0, 255).astype(np.uint8)


def _run(args: argparse.Namespace) -> int:
    import imageio.v3 as iio

    from fly360.render import render
    from fly360.scene.io import load_scene
    from fly360.scene.primitives import SceneBatch

    check_output(args.out, force=args.force)
    if args.rgb is not None:
        check_output(args.rgb, force=args.force, flag="--rgb")
    if args.rgb is not None and args.rgb.resolve() == args.out.resolve():
        raise Fly360Error("--rgb and --out name the same file")
    if args.fov is not None and args.rig in ("erp", "cube"):
        raise Fly360Error(f"--fov does not apply to the {args.rig} rig")
    width = args.width if args.width is not None else (2 * args.height if args.rig == "erp" else args.height)
    try:
        rig = make_rig(args.rig, args.height, width, args.fov)
    except ValueError as exc:
        raise Fly360Error(str(exc)) from None
    scenes = SceneBatch.from_scenes([load_scene(args.scene)])
    position = torch.tensor([args.position], dtype=torch.float32)
    rotation = rpy_to_matrix(torch.tensor([[math.radians(a) for a in args.rpy]], dtype=torch.float64)).float()
    result = render(scenes, rig, position, rotation, args.max_range, rgb=args.rgb is not None, backend=args.renderer)
    depth = result.depth[0].cpu().numpy().astype(np.float32)
    with atomic_file(args.out) as tmp, open(tmp, "wb") as f:
        np.save(f, depth[0] if rig.num_views == 1 else depth)
    print(f"wrote {args.out}: {rig.name} depth {tuple(depth.shape)} metres, max range {args.max_range:g}")
    if args.rgb is not None:
        with atomic_file(args.rgb) as tmp:
            iio.imwrite(tmp, tile_views(result.rgb[0].cpu().numpy()))
        print(f"wrote {args.rgb}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("render", help="render depth (and RGB) of a scene file from one pose")
    p.add_argument("scene", type=Path, help="scene JSON file")
    p.add_argument("--rig", choices=RIG_NAMES, default="erp", help="camera rig (default erp)")
    p.add_argument("--height", type=positive_int, default=64, help="image height (multi-view rigs: square views)")
    p.add_argument("--width", type=positive_int, default=None,
                   help="image width (erp, pinhole; default: 2 x height for erp)")  # fmt: skip
    p.add_argument("--position", type=finite_float, nargs=3, metavar=("X", "Y", "Z"), default=(0.0, 0.0, 1.5),
                   help="camera position in the world (m, default 0 0 1.5)")  # fmt: skip
    p.add_argument("--rpy", type=finite_float, nargs=3, metavar=("R", "P", "Y"), default=(0.0, 0.0, 0.0),
                   help="camera roll, pitch, yaw (degrees)")  # fmt: skip
    p.add_argument("--max-range", type=positive_float, default=50.0, help="far plane (m, default 50)")
    p.add_argument("--fov", type=positive_float, default=None,
                   help="degrees (pinhole: horizontal; fisheye: full)")  # fmt: skip
    renderer = p.add_argument("--renderer", choices=("cpu", "torch"), default="cpu",
                              help="cpu (numba, default) or torch (any device)")  # fmt: skip
    alias(p, "--backend", renderer)
    p.add_argument("--out", type=Path, required=True, help="depth .npy output")
    p.add_argument("--rgb", type=Path, default=None, help="also write an RGB picture (png)")
    add_force(p, "output file")
    p.set_defaults(func=_run)
