"""``fly360 demo``: the README's main job.

Until the benchmark and shipped weights exist, the demo generates a park world, renders a panorama (RGB and
metric depth) from one of its free spawn points, and saves the pictures a person can look at.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import torch

from fly360.cameras import erp_rig
from fly360.geometry import rpy_to_matrix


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


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="the main demo: render a panorama of a generated park world")
    p.add_argument("--out", type=Path, default=Path("demo"), help="output directory")
    p.add_argument("--env", default="park")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=lambda a: run_demo(a.out, env=a.env, seed=a.seed) and 0)
