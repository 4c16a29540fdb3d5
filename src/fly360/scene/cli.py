"""``fly360 scene generate`` and ``fly360 scene show``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from fly360.errors import Fly360Error
from fly360.flags import add_force, non_negative_int, positive_float
from fly360.runs.folders import atomic_file, check_output


def _option(text: str) -> tuple[str, object]:
    """``KEY=VALUE`` with VALUE read as JSON when it parses (numbers, true/false, null), else a string."""
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value


def _generate(args: argparse.Namespace) -> int:
    from fly360.scene.generators import generate
    from fly360.scene.io import save_scene

    check_output(args.out, force=args.force)
    scene = generate(args.env, args.seed, args.density, **dict(args.option or []))
    with atomic_file(args.out) as tmp:
        save_scene(scene, tmp)
    print(f"wrote {args.out}: {scene.name}, {scene.num_primitives} primitives, {len(scene.spawn_points)} spawn points")
    return 0


def _load_trajectory(path: Path) -> np.ndarray:
    try:
        return np.loadtxt(path, delimiter=",", ndmin=2) if path.suffix == ".csv" else np.load(path)
    except FileNotFoundError:
        raise Fly360Error(f"{path}: no such trajectory file") from None
    except (OSError, ValueError) as exc:
        raise Fly360Error(f"{path}: cannot read trajectory ({exc})") from None


def _show(args: argparse.Namespace) -> int:
    from fly360.scene.io import load_scene
    from fly360.scene.show import draw_top_down

    check_output(args.out, force=args.force)
    scene = load_scene(args.scene)
    tracks = [_load_trajectory(Path(p)) for p in args.trajectory or []]
    with atomic_file(args.out) as tmp:
        draw_top_down(scene, tmp, trajectory=tracks or None, title=args.title)
    print(f"wrote {args.out}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    from fly360.scene.generators import ENVS

    scene = subparsers.add_parser("scene", help="generate scene files and draw them")
    sub = scene.add_subparsers(dest="scene_command", required=True, metavar="ACTION")
    gen = sub.add_parser("generate", help="write a procedural world as a scene JSON file")
    gen.add_argument("--env", required=True, choices=sorted(ENVS), help="procedural world")
    gen.add_argument("--seed", type=non_negative_int, default=0, help="world seed (default 0)")
    gen.add_argument("--density", type=positive_float, default=1.0, help="object-count multiplier (default 1)")
    gen.add_argument(
        "--option", type=_option, action="append", metavar="KEY=VALUE",
        help="world option, repeatable (train: kind=clutter|forest|indoor, moving=0.3, max_speed=3)",
    )  # fmt: skip
    gen.add_argument("--out", required=True, type=Path, help="scene JSON file to write")
    add_force(gen, "file")
    gen.set_defaults(func=_generate)
    show = sub.add_parser("show", help="draw a scene file from above (PNG, SVG, PDF by suffix)")
    show.add_argument("scene", type=Path, help="scene JSON file")
    show.add_argument("--out", required=True, type=Path, help="picture to write (.png, .svg, .pdf)")
    show.add_argument("--title", help="title over the picture (default: the scene's name)")
    show.add_argument(
        "--trajectory", action="append", metavar="FILE",
        help="positions to overlay, .npy (N,2|3) or .csv; repeatable",
    )  # fmt: skip
    add_force(show, "file")
    show.set_defaults(func=_show)
