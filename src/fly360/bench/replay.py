"""Seeing a run: a per-run trajectory plot and an episode video (ERP depth beside a top-down view).

Both read only the run directory (``results.json``, ``episodes.npz``, ``scenes/``). The video re-renders the
drone's ERP depth at every recorded pose with the launched spheres where they were, and marks the collision
moments (red frame, red crosses on the map). MP4 needs the ``imageio-ffmpeg`` package; ``.gif`` always works.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from fly360.bench.metrics import contact_onsets
from fly360.bench.protocol import load_results
from fly360.cameras import erp_rig
from fly360.errors import Fly360Error
from fly360.geometry import rotation_from_up_and_yaw
from fly360.render import render
from fly360.scene.io import load_scene
from fly360.scene.primitives import Scene, SceneBatch
from fly360.scene.show import _colour, _footprint
from fly360.sim.obstacles import add_spheres, set_spheres


def _load(run_dir: str | Path) -> tuple[dict, dict[str, np.ndarray]]:
    doc = load_results(run_dir)
    path = Path(run_dir) / "episodes.npz"
    if not path.is_file():
        raise Fly360Error(f"{run_dir}: episodes.npz missing (re-run fly360 bench)")
    with np.load(path) as z:
        return doc, {k: z[k] for k in z.files}


def _scene(run_dir: str | Path, trial: int) -> Scene:
    return load_scene(Path(run_dir) / "scenes" / f"trial_{trial:02d}.json")


def draw_world(ax, scene: Scene, layout: dict) -> None:
    """Footprints of the static world, the goal path (or hover point) and the subject on a matplotlib axis."""
    from matplotlib.patches import Circle, Polygon

    for p in (*scene.spheres, *scene.cylinders, *scene.boxes):
        poly, radius, _bottom, _top = _footprint(p)
        style = {"facecolor": _colour(p.material), "edgecolor": "black", "linewidth": 0.3, "alpha": 0.8}
        ax.add_patch(Circle(p.center[:2], radius, **style) if poly is None else Polygon(poly, closed=True, **style))
    path = np.array(layout["path"])
    if len(path) > 1:
        closed = np.concatenate([path, path[:1]]) if layout["closed"] else path
        walker = layout.get("offset") is not None  # follow: the path is the target's, the goal rides ahead of it
        ax.plot(closed[:, 0], closed[:, 1], "--", color="darkorange" if walker else "royalblue", lw=1.0,
                label="target path" if walker else "goal path")  # fmt: skip
    else:
        ax.plot(path[0, 0], path[0, 1], "P", color="royalblue", ms=9, label="hover point")
    if layout["subject"] is not None:
        ax.plot(layout["subject"][0], layout["subject"][1], "*", color="gold", mec="black", ms=12, label="subject")


def _limits(ax, scene: Scene, pts: np.ndarray, pad: float = 3.0) -> None:
    lo, hi = pts[:, :2].min(0) - pad, pts[:, :2].max(0) + pad
    if scene.bounds is not None:
        x0, x1, y0, y1 = scene.bounds
        lo, hi = np.maximum(lo, (x0, y0)), np.minimum(hi, (x1, y1))
    half = max(hi - lo) / 2 + 1.0
    mid = (lo + hi) / 2
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_aspect("equal")


def plot_run(run_dir: str | Path, out: str | Path) -> Path:
    """One panel per trial: world, goal path, flown trajectory, collision moments (red x)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    doc, rec = _load(run_dir)
    n = len(doc["episodes"])
    cols = min(n, 5)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 3.2 * rows + 0.4), squeeze=False)
    for i in range(rows * cols):
        ax = axes.flat[i]
        if i >= n:
            ax.axis("off")
            continue
        scene, layout, ep = _scene(run_dir, i), doc["layouts"][i], doc["episodes"][i]
        draw_world(ax, scene, layout)
        p, hit = rec["p"][:, i], rec["hit"][:, i]
        ax.plot(p[:, 0], p[:, 1], "-", color="black", lw=0.8)
        onset = contact_onsets(hit)
        ax.plot(p[onset, 0], p[onset, 1], "x", color="red", ms=7, mew=2)
        _limits(ax, scene, np.concatenate([p, np.array(layout["path"])]))
        ax.set_title(f"trial {i}: CT {ep['collision_time']:.2f} s, {ep['collisions']} hits", fontsize=8)
        ax.tick_params(labelsize=6)
    fig.suptitle(doc["line"].replace("  track", "\ntrack", 1), fontsize=8)
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def plot_trial(run_dir: str | Path, trial: int, out: str | Path) -> Path:
    """Top-down picture of one trial: the world, the target's path (follow), the goal's path, the drone's track,
    the thrown spheres that hit it (where they were) and each contact (red x)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    doc, rec = _load(run_dir)
    n = len(doc["episodes"])
    if not 0 <= trial < n:
        raise Fly360Error(f"--episode must be in 0..{n - 1} for {run_dir}, got {trial}")
    scene, layout, ep = _scene(run_dir, trial), doc["layouts"][trial], doc["episodes"][trial]
    p, goal, hit = rec["p"][:, trial], rec["goal"][:, trial], rec["hit"][:, trial]
    fig, ax = plt.subplots(figsize=(7.5, 7.5))
    draw_world(ax, scene, layout)
    if len(layout["path"]) > 1:
        ax.plot(goal[:, 0], goal[:, 1], "-", color="royalblue", lw=0.8, alpha=0.8, label="goal")
    ax.plot(p[:, 0], p[:, 1], "-", color="black", lw=1.0, label="drone")
    ax.plot(p[0, 0], p[0, 1], "o", color="black", ms=6, label="start")
    onset = np.flatnonzero(contact_onsets(hit))
    radius = float(doc["setting"]["radius"])
    for k in onset:  # the thrown sphere nearest the drone at a contact, if it is the one that hit
        balls = rec["obstacles"][k, trial]
        if balls.size:
            near = np.linalg.norm(balls - p[k], axis=-1)
            j = int(near.argmin())
            if near[j] < radius + float(doc["setting"]["drone_radius"]) + 0.3:
                ax.add_patch(Circle(balls[j, :2], radius, facecolor="red", alpha=0.35, edgecolor="red"))
    ax.plot(p[onset, 0], p[onset, 1], "x", color="red", ms=9, mew=2, label="contact")
    _limits(ax, scene, np.concatenate([p, goal, np.array(layout["path"])[: len(p)]]), pad=2.0)
    ax.legend(loc="upper right", fontsize=8)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    s = doc["setting"]
    ax.set_title(f"{s['label']} {s['method']} trial {trial}: {ep['collisions']} contacts, CT "
                 f"{ep['collision_time']:.2f} s, tracking error {ep['tracking_error']:.2f} m", fontsize=9)  # fmt: skip
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _writer(out: Path, fps: float):
    import imageio.v2 as imageio

    if out.suffix.lower() not in (".mp4", ".gif"):
        raise Fly360Error(f"{out}: video must end in .mp4 or .gif")
    if out.suffix.lower() == ".mp4":
        return imageio.get_writer(out, fps=fps, macro_block_size=1)
    return imageio.get_writer(out, duration=1000.0 / fps, loop=0)


def replay(run_dir: str | Path, episode: int, out: str | Path, *, stride: int = 1,
           max_frames: int | None = None) -> Path:  # fmt: skip
    """Write a video of trial ``episode``: ERP depth (left) and the top-down view (right)."""
    out = Path(out)
    frames = episode_frames(run_dir, episode, stride=stride, max_frames=max_frames)
    writer = _writer(out, max(1.0, 15.0 / stride))
    try:
        for frame in frames:
            writer.append_data(frame)
    finally:
        writer.close()
    return out


def replay_side_by_side(run_dirs: list[str | Path], episode: int, out: str | Path, *, stride: int = 1,
                        max_frames: int | None = None) -> Path:  # fmt: skip
    """One video of the same trial flown by several methods, their replays stacked top to bottom."""
    out = Path(out)
    streams = [episode_frames(d, episode, stride=stride, max_frames=max_frames) for d in run_dirs]
    writer = _writer(out, max(1.0, 15.0 / stride))
    try:
        for frames in zip(*streams, strict=False):  # runs of one setting have the same number of steps
            width = max(f.shape[1] for f in frames)
            padded = [np.pad(f, ((0, 0), (0, width - f.shape[1]), (0, 0)), constant_values=255) for f in frames]
            writer.append_data(np.concatenate(padded, 0))
    finally:
        writer.close()
        for stream in streams:
            stream.close()
    return out


def episode_frames(run_dir: str | Path, episode: int, *, stride: int = 1, max_frames: int | None = None):
    """RGB frames ``(H, W, 3)`` uint8 of trial ``episode``'s replay: ERP depth (left), top-down view (right).

    Checks its arguments at once (not at the first frame) and returns the frame generator."""
    doc, rec = _load(run_dir)
    n = len(doc["episodes"])
    if not 0 <= episode < n:
        raise Fly360Error(f"--episode must be in 0..{n - 1} for {run_dir}, got {episode}")
    if stride < 1:
        raise Fly360Error(f"--stride must be >= 1, got {stride}")
    return _frames(run_dir, doc, rec, episode, stride, max_frames)


def _frames(run_dir: str | Path, doc: dict, rec: dict[str, np.ndarray], episode: int, stride: int,
            max_frames: int | None):  # fmt: skip
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    setting, layout = doc["setting"], doc["layouts"][episode]
    scene = _scene(run_dir, episode)
    k = rec["obstacles"].shape[2]
    batch, slots = add_spheres(SceneBatch.from_scenes([scene]), k, float(setting["radius"]))
    rig, max_range = erp_rig(), 30.0
    frames = range(0, rec["p"].shape[0], stride)
    if max_frames is not None:
        frames = frames[:max_frames]

    fig, (ax_d, ax_m) = plt.subplots(1, 2, figsize=(12.8, 4.8), gridspec_kw={"width_ratios": [1.45, 1]})
    image = ax_d.imshow(np.zeros((64, 128)), cmap="turbo_r", vmin=0.0, vmax=12.0, extent=(180, -180, -90, 90))
    ax_d.set_xlabel("longitude (deg, 0 = forward, left half = left)")
    ax_d.set_ylabel("latitude (deg)")
    fig.colorbar(image, ax=ax_d, fraction=0.025, label="distance (m)")
    draw_world(ax_m, scene, layout)
    p_all = rec["p"][:, episode]
    _limits(ax_m, scene, np.concatenate([p_all, np.array(layout["path"])]), pad=8.0 if k else 4.0)
    from matplotlib.patches import Rectangle

    (trail,) = ax_m.plot([], [], "-", color="black", lw=1.0)
    (drone,) = ax_m.plot([], [], "o", color="black", ms=6)
    (heading,) = ax_m.plot([], [], "-", color="black", lw=2)
    (goal,) = ax_m.plot([], [], "s", color="royalblue", ms=5)
    (balls,) = ax_m.plot([], [], "o", color="red", alpha=0.6, ms=8)
    (hits,) = ax_m.plot([], [], "x", color="red", ms=9, mew=2)
    alarm = Rectangle((0, 0), 1, 1, transform=ax_d.transAxes, fill=False, edgecolor="red", lw=5, clip_on=False)
    ax_d.add_patch(alarm)
    title = fig.text(0.5, 0.96, "", ha="center", va="top", fontsize=11)
    dynamic = [(ax_d, image), (ax_d, alarm), (ax_m, trail), (ax_m, goal), (ax_m, balls), (ax_m, hits),
               (ax_m, drone), (ax_m, heading), (None, title)]  # fmt: skip
    for _, artist in dynamic:
        artist.set_animated(True)
    fig.canvas.draw()  # static parts once; each frame restores them and redraws only the moving artists
    background = fig.canvas.copy_from_bbox(fig.bbox)
    hit = rec["hit"][:, episode]
    onset = contact_onsets(hit)
    t = np.cumsum(rec["dt"][:, episode])
    ct = np.cumsum(rec["dt"][:, episode] * hit)
    head = f"{doc['setting']['label']} {doc['setting']['method']} trial {episode}"
    try:
        for i in frames:
            p = torch.from_numpy(rec["p"][i, episode][None]).float()
            centres = torch.from_numpy(rec["obstacles"][i, episode][None]).float()
            scenes = set_spheres(batch, slots, center=centres) if k else batch
            up = torch.from_numpy(rec["up"][i, episode][None]).float()
            rot = rotation_from_up_and_yaw(up, torch.tensor([float(rec["yaw"][i, episode])]))
            image.set_data(render(scenes, rig, p, rot, max_range).depth[0, 0].numpy())
            trail.set_data(p_all[: i + 1, 0], p_all[: i + 1, 1])
            x, y, yaw = p_all[i, 0], p_all[i, 1], float(rec["yaw"][i, episode])
            drone.set_data([x], [y])
            heading.set_data([x, x + 1.2 * np.cos(yaw)], [y, y + 1.2 * np.sin(yaw)])
            goal.set_data([rec["goal"][i, episode, 0]], [rec["goal"][i, episode, 1]])
            ob = rec["obstacles"][i, episode]
            ob = ob[np.abs(ob).max(-1) < 1e4] if k else np.zeros((0, 3))
            balls.set_data(ob[:, 0], ob[:, 1])
            done = onset[: i + 1]
            hits.set_data(p_all[: i + 1][done, 0], p_all[: i + 1][done, 1])
            flag = "   COLLISION" if hit[i] else ""
            title.set_text(f"{head}   t = {t[i]:5.1f} s   collision time {ct[i]:.2f} s{flag}")
            title.set_color("red" if hit[i] else "black")
            alarm.set_visible(bool(hit[i]))
            fig.canvas.restore_region(background)
            for ax, artist in dynamic:
                (ax or fig).draw_artist(artist)
            yield np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    finally:
        plt.close(fig)
