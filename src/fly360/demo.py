"""``fly360 demo``: the README's main job.

It generates a park world and renders a panorama (RGB and the policy's 64x128 metric depth) from a free
spawn point, then flies the benchmark's easiest hover setting (3 spheres of 0.3 m thrown at 2.5 m/s) with
the references that need no training (``no-avoid``, ``oracle``) and the shipped ``fly360`` and
``zhang2025-cnn`` checkpoints under ``weights/``, printing one SR/CT line each, and writes a trajectory plot
per method, an SR/CT comparison plot and a video of the two policies flying the same trial.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import torch

from fly360.cameras import erp_rig
from fly360.errors import Fly360Error
from fly360.flags import add_force, non_negative_int, positive_float
from fly360.geometry import rpy_to_matrix
from fly360.runs.folders import check_output
from fly360.shipped import weights_dir


def run_demo(out: Path, *, env: str = "park", seed: int = 0, height: int = 256, width: int = 512) -> dict[str, Path]:
    """Render the demo panorama; returns the paths written."""
    import imageio.v3 as iio
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from fly360.render import render
    from fly360.scene import SceneBatch
    from fly360.scene.generators import generate
    from fly360.scene.io import save_scene
    from fly360.scene.show import draw_top_down

    out.mkdir(parents=True, exist_ok=True)
    scene = generate(env, seed)
    position = torch.tensor([scene.spawn_points[0]], dtype=torch.float32)
    rotation = rpy_to_matrix(torch.tensor([[0.0, 0.0, math.radians(30.0)]]))
    batch = SceneBatch.from_scenes([scene])
    big = render(batch, erp_rig(height, width), position, rotation, max_range=50.0, rgb=True)
    policy_view = render(batch, erp_rig(64, 128), position, rotation, max_range=50.0)

    paths = {
        "scene": out / f"{env}-{seed}.json",
        "top_down": out / "scene.png",
        "panorama": out / "panorama.png",
        "depth": out / "depth.png",
        "depth_npy": out / "depth-64x128.npy",
    }
    save_scene(scene, paths["scene"])
    p = position[0].tolist()
    draw_top_down(scene, paths["top_down"], trajectory=np.array([p]), title=f"{env} seed {seed}")
    iio.imwrite(paths["panorama"], (big.rgb[0, 0].clamp(0, 1).numpy() * 255).astype(np.uint8))
    depth = policy_view.depth[0, 0].numpy()
    np.save(paths["depth_npy"], depth.astype(np.float32))
    fig, ax = plt.subplots(figsize=(8, 4.4))
    im = ax.imshow(depth, cmap="turbo_r", extent=(180, -180, -90, 90), vmin=0, vmax=min(30.0, float(depth.max())))
    ax.set_xlabel("longitude (deg, + = left)")
    ax.set_ylabel("latitude (deg)")
    ax.set_title("policy input: 64x128 ERP radial distance (m)")
    fig.colorbar(im, ax=ax, shrink=0.8, label="m")
    fig.tight_layout()
    fig.savefig(paths["depth"], dpi=110)
    plt.close(fig)
    where = np.round(p, 2).tolist()
    print(f"rendered {env} seed {seed} from {where}: nearest surface {depth.min():.2f} m (ground included)")
    for name, path in paths.items():
        print(f"  {name:9s} {path}")
    return paths


def run_hover_demo(out: Path, *, trials: int, duration: float, seed: int, weights: Path) -> dict[str, Path]:
    """Hover in the park with the references and the shipped checkpoints (``fly360`` beside ``zhang2025-cnn``).

    Writes each method's run and trajectory plot, ``hover-comparison.png`` (SR and CT per method) and
    ``hover-side-by-side.mp4`` (trial 0 flown by the shipped policies). Returns the paths written."""
    from fly360.bench import Setting, run, save
    from fly360.bench.replay import plot_run, replay_side_by_side
    from fly360.tasks import TaskSpec

    methods = [("no-avoid", None), ("oracle", None), *learned_checkpoints(weights)]
    spec = TaskSpec("hover", env="park", objects=3, speed=2.5, duration=duration)
    title = f"hover, park, 3 spheres of 0.3 m at 2.5 m/s, {trials} trials of {duration:g} s"
    paths: dict[str, Path] = {}
    summaries: dict[str, dict] = {}
    for method, checkpoint in methods:
        result = run(Setting(spec, method, checkpoint, trials=trials, seed=seed))
        run_dir = out / f"hover-{method}"
        save(result, run_dir)
        paths[method] = plot_run(run_dir, out / f"hover-{method}.png")
        summaries[method] = result.summary
        print(result.line())
    paths["comparison"] = _comparison_plot(summaries, out / "hover-comparison.png", title)
    paths["video"] = replay_side_by_side([out / f"hover-{m}" for m in SHIPPED], 0, out / "hover-side-by-side.mp4",
                                         stride=2)  # fmt: skip
    for name, path in paths.items():
        print(f"  {name:14s} {path}")
    return paths


SHIPPED = ("fly360", "zhang2025-cnn")  # the paper's method and its strongest forward-view baseline


def learned_checkpoints(weights: Path) -> list[tuple[str, str | None]]:
    """``(method, checkpoint folder)`` of the policies the demo flies; a missing one is an error."""
    for name in SHIPPED:
        if not (weights / name / "config.json").is_file():
            raise Fly360Error(f"--weights {weights}: no {name} checkpoint ({name}/config.json); the demo flies "
                              f"{' and '.join(SHIPPED)}; the shipped ones are in {weights_dir()}")  # fmt: skip
    return [(name, str(weights / name)) for name in SHIPPED]


def _comparison_plot(summaries: dict[str, dict], path: Path, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(summaries)
    fig, (ax_sr, ax_ct) = plt.subplots(1, 2, figsize=(9, 3.4))
    colours = ["0.6", "0.3", "tab:blue", "tab:orange", "tab:green"][: len(names)]
    sr = [100 * summaries[n]["sr"] for n in names]
    interval = [[s - 100 * summaries[n]["sr_low"] for s, n in zip(sr, names, strict=True)],
                [100 * summaries[n]["sr_high"] - s for s, n in zip(sr, names, strict=True)]]  # fmt: skip
    ax_sr.bar(names, sr, yerr=interval, capsize=3, color=colours)
    ax_sr.set_ylabel("success rate (%), 95% interval")
    ax_sr.set_ylim(0, 100)
    ax_ct.bar(names, [summaries[n]["ct"] for n in names], color=colours)
    ax_ct.set_ylabel("collision time per trial (s)")
    for ax in (ax_sr, ax_ct):
        ax.tick_params(axis="x", labelrotation=20)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def register(sub: argparse._SubParsersAction) -> None:
    from fly360.scene.generators import EVAL_ENVS

    p = sub.add_parser("demo", help="the main demo: a panorama of a generated park world, then a short hover benchmark")
    p.add_argument("--out", type=Path, default=Path("demo"), help="output folder (default demo)")
    p.add_argument("--env", default="park", choices=EVAL_ENVS, help="world of the panorama (default park)")
    p.add_argument("--seed", type=non_negative_int, default=0, help="world and trial seed (default 0)")
    p.add_argument("--trials", type=non_negative_int, default=4, help="hover trials per method (0: panorama only)")
    p.add_argument("--duration", type=positive_float, default=30.0,
                   help="hover episode length, s (the benchmark: 120)")  # fmt: skip
    p.add_argument("--weights", type=Path, default=None,
                   help="folder of checkpoints (default: the shipped weights, package data)")  # fmt: skip
    add_force(p, "output folder")
    p.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    check_output(args.out, folder=True, force=args.force)
    weights = args.weights or weights_dir()
    if args.trials > 0 or args.weights is not None:
        learned_checkpoints(weights)  # refused before any work
    run_demo(args.out, env=args.env, seed=args.seed)
    if args.trials > 0:
        run_hover_demo(args.out, trials=args.trials, duration=args.duration, seed=args.seed, weights=weights)
    return 0
