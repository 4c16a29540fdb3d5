"""Top-down pictures and the ``fly360 scene`` commands end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest
from matplotlib.image import imread

from fly360.cli import main
from fly360.errors import Fly360Error
from fly360.scene import Box, Scene
from fly360.scene.generators import generate
from fly360.scene.io import load_scene, save_scene
from fly360.scene.materials import MATERIALS
from fly360.scene.show import draw_top_down


def test_picture_draws_rotated_boxes_to_scale(tmp_path) -> None:
    """A red box turned by 0.4 rad left of a blue axis-aligned one, both 4 m square: the colours sit on the
    right sides and their widths in pixels keep the ratio of their x extents, 4 (cos 0.4 + sin 0.4) : 4."""
    scene = Scene(
        boxes=[
            Box((-5.0, 0.0, 1.0), (2.0, 2.0, 1.0), 0.4, "paint-red"),
            Box((5.0, 0.0, 1.0), (2.0, 2.0, 1.0), 0.0, "paint-blue"),
        ],
        bounds=(-10.0, 10.0, -10.0, 10.0),
        spawn_points=[(0.0, 5.0, 1.5)],
    )
    path = tmp_path / "two.png"
    draw_top_down(scene, path, trajectory=np.array([[0.0, -8.0, 1.0], [0.0, 8.0, 2.0]]))
    img = imread(path)[:, : int(0.78 * imread(path).shape[1]), :3]  # the map, without the legend at the right
    background = 0.5 * np.array(MATERIALS["grass"][0]) + 0.5

    def columns(material: str) -> np.ndarray:
        fill = 0.95 * np.array(MATERIALS[material][0]) + 0.05 * background  # alpha 0.95 over the ground
        return np.where((np.abs(img - fill) < 0.03).all(-1))[1]

    red, blue = columns("paint-red"), columns("paint-blue")
    assert len(red) > 1000 and len(blue) > 1000
    assert red.max() < blue.min()
    ratio = (red.max() - red.min()) / (blue.max() - blue.min())
    assert ratio == pytest.approx(np.cos(0.4) + np.sin(0.4), rel=0.03)


@pytest.mark.parametrize("env", ["train", "factory"])
def test_world_pictures(tmp_path, env: str) -> None:
    path = tmp_path / f"{env}.png"
    draw_top_down(generate(env, 0), path, title="t")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert imread(path).shape[0] > 300


def test_bad_trajectory(tmp_path) -> None:
    with pytest.raises(Fly360Error, match="trajectory 0"):
        draw_top_down(Scene(), tmp_path / "x.png", trajectory=np.zeros((4, 5)))
    with pytest.raises(Fly360Error, match="NaN"):
        draw_top_down(Scene(), tmp_path / "x.png", trajectory=[np.array([[0.0, np.nan]])])


def test_cli_generate_and_show(tmp_path, capsys) -> None:
    out = tmp_path / "park.json"
    assert main(["scene", "generate", "--env", "park", "--seed", "3", "--density", "1.0", "--out", str(out)]) == 0
    assert load_scene(out) == generate("park", 3)
    assert "park-0003" in capsys.readouterr().out
    traj = tmp_path / "t.npy"
    np.save(traj, np.array([[0.0, 0.0], [5.0, 5.0]]))
    png = tmp_path / "park.png"
    assert main(["scene", "show", str(out), "--out", str(png), "--trajectory", str(traj)]) == 0
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_cli_train_option(tmp_path) -> None:
    out = tmp_path / "t.json"
    assert main(["scene", "generate", "--env", "train", "--seed", "2", "--option", "kind=indoor",
                 "--option", "moving=0.5", "--out", str(out)]) == 0  # fmt: skip
    assert load_scene(out) == generate("train", 2, kind="indoor", moving=0.5)


def test_cli_bad_file_exit_2(tmp_path, capsys) -> None:
    bad = tmp_path / "bad.json"
    save_scene(generate("park", 0, spawn_count=0), bad)
    d = json.loads(bad.read_text())
    d["cylinders"][3]["radius"] = -0.2
    bad.write_text(json.dumps(d))
    assert main(["scene", "show", str(bad), "--out", str(tmp_path / "b.png")]) == 2
    err = capsys.readouterr().err
    assert "fly360 scene: error:" in err and str(bad) in err and "cylinders[3].radius: must be > 0" in err
    assert "Traceback" not in err
    assert not (tmp_path / "b.png").exists()
    assert main(["scene", "show", str(tmp_path / "missing.json"), "--out", str(tmp_path / "m.png")]) == 2
    assert "no such scene file" in capsys.readouterr().err


def test_cli_bad_generate_arguments(tmp_path, capsys) -> None:
    args = ["scene", "generate", "--env", "park", "--out", str(tmp_path / "p.json")]
    assert main([*args, "--density", "0"]) == 2
    assert "density" in capsys.readouterr().err
    assert main([*args, "--option", "kind=forest"]) == 2
    assert "takes options" in capsys.readouterr().err
    assert main(["scene", "generate", "--env", "moon", "--out", "x.json"]) == 2  # argparse refuses an unknown env
