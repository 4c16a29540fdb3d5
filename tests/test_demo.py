"""The README's main job end to end: ``fly360 demo`` with two (untrained, small) shipped checkpoints."""

from __future__ import annotations

from pathlib import Path

import imageio.v3 as iio

from fly360.cli import main
from fly360.policies import build, save


def test_demo_flies_both_shipped_policies_and_writes_plots_and_video(tmp_path: Path, capsys) -> None:
    weights = tmp_path / "weights"
    save(build("fly360", height=16, width=32, hidden=16), weights / "fly360")
    save(build("zhang2025-cnn", height=24, width=32, pool=2, hidden=16), weights / "zhang2025-cnn")
    out = tmp_path / "demo"
    args = ["demo", "--out", str(out), "--trials", "2", "--duration", "2", "--weights", str(weights)]
    assert main(args) == 0
    printed = capsys.readouterr().out
    for method in ("no-avoid", "oracle", "fly360", "zhang2025-cnn"):
        assert f"{method} hover park K=3" in printed and (out / f"hover-{method}" / "results.json").is_file()
    for name in ("panorama.png", "depth.png", "hover-comparison.png", "hover-fly360.png"):
        assert (out / name).stat().st_size > 1000, name
    video = iio.imread(out / "hover-side-by-side.mp4")
    frames, height, width = video.shape[:3]
    assert frames >= 10 and height > width / 2  # two replays stacked


def test_demo_refuses_a_weights_folder_without_the_learned_policies(tmp_path: Path, capsys) -> None:
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--trials", "1", "--duration", "1", "--weights", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "no fly360 checkpoint" in err and "Traceback" not in err
    assert not out.exists()  # refused before any work


def test_demo_from_another_folder_flies_the_shipped_policies(tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)  # no weights/ here: the shipped ones are package data
    assert main(["demo", "--out", "d", "--trials", "1", "--duration", "1"]) == 0
    printed = capsys.readouterr().out
    for method in ("fly360", "zhang2025-cnn"):
        assert f"{method} hover park K=3" in printed and (tmp_path / "d" / f"hover-{method}" / "results.json").is_file()
    assert main(["demo", "--out", "d", "--trials", "0"]) == 2  # an existing output is kept ...
    assert "--force" in capsys.readouterr().err
    assert main(["demo", "--out", "d", "--trials", "0", "--force"]) == 0  # ... unless asked
