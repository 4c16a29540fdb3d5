"""The command line as a user meets it: output paths, labels from checkpoints, the flag vocabulary, help text,
and benchmarks stopped by a signal keeping their work."""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fly360.cli import build_parser, main
from fly360.policies import build, save

SCENE = ["scene", "generate", "--env", "park", "--seed", "1"]


def _subcommands(parser: argparse.ArgumentParser, prefix: str = "fly360"):
    """``(name, parser)`` for every sub-command, nested ones included."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield f"{prefix} {name}", sub
                yield from _subcommands(sub, f"{prefix} {name}")


def test_every_flag_has_help_and_the_top_level_help_is_plain_text(capsys) -> None:
    missing = [f"{name} {a.option_strings[0] if a.option_strings else a.dest}"
               for name, sub in _subcommands(build_parser()) for a in sub._actions
               if not isinstance(a, argparse._HelpAction | argparse._SubParsersAction) and a.help is None]  # fmt: skip
    assert missing == []
    assert main(["--help"]) == 0
    assert "``" not in capsys.readouterr().out


def test_worlds_tasks_and_backends_offer_their_choices() -> None:
    by_flag = {(name, a.option_strings[0]): a for name, sub in _subcommands(build_parser()) for a in sub._actions
               if a.option_strings}  # fmt: skip
    for key in [("fly360 bench", "--task"), ("fly360 bench", "--env"), ("fly360 demo", "--env"),
                ("fly360 bench", "--depth"), ("fly360 fly", "--depth"), ("fly360 depth-eval", "--depth"),
                ("fly360 sitl", "--env"), ("fly360 render", "--renderer")]:  # fmt: skip
        assert by_flag[key].choices, key


@pytest.mark.parametrize(
    "argv",
    [
        ["render", "{scene}", "--out", "{afile}/d.npy"],
        ["render", "{scene}", "--out", "{tmp}/d.npy", "--rgb", "{afile}/v.png"],
        [*SCENE, "--out", "{afile}/park.json"],
        ["export", "{ckpt}", "--out", "{afile}/p.onnx"],
        ["bench", "--method", "no-avoid", "--out", "{afile}/run"],
        ["train", "--preset", "tiny", "--out", "{afile}/run"],
        ["demo", "--out", "{afile}/demo"],
    ],
    ids=["render", "render-rgb", "scene", "export", "bench", "train", "demo"],
)
def test_an_output_under_a_file_is_refused_before_any_work(argv: list[str], tmp_path: Path, capsys) -> None:
    afile = tmp_path / "afile"
    afile.write_text("not a folder")
    scene = tmp_path / "park.json"
    ckpt = tmp_path / "ckpt"
    save(build("fly360", height=16, width=32, hidden=16), ckpt)
    assert main([*SCENE, "--out", str(scene)]) == 0
    before = sorted(p.name for p in tmp_path.iterdir())
    capsys.readouterr()
    fill = {"scene": scene, "afile": afile, "tmp": tmp_path, "ckpt": ckpt}
    assert main([a.format(**fill) for a in argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "is a file, not a folder" in err and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written, not even the first file


def test_missing_parents_are_created_and_existing_outputs_need_force(tmp_path: Path, capsys) -> None:
    scene = tmp_path / "new" / "deeper" / "park.json"
    assert main([*SCENE, "--out", str(scene)]) == 0
    text = scene.read_text()
    assert main(["scene", "generate", "--env", "park", "--seed", "2", "--out", str(scene)]) == 2
    assert "already exists; pass --force" in capsys.readouterr().err and scene.read_text() == text
    assert main(["scene", "generate", "--env", "park", "--seed", "2", "--out", str(scene), "--force"]) == 0
    assert scene.read_text() != text
    depth = tmp_path / "a" / "d.npy"
    png = tmp_path / "b" / "v.png"
    assert main(["render", str(scene), "--height", "8", "--out", str(depth), "--rgb", str(png)]) == 0
    assert np.load(depth).shape == (8, 16) and png.stat().st_size > 0
    assert main(["render", str(scene), "--height", "8", "--out", str(depth)]) == 2
    assert main(["render", str(scene), "--height", "8", "--out", str(depth), "--force"]) == 0
    leftovers = [p.name for p in tmp_path.rglob("*") if ".tmp" in p.name]
    assert leftovers == []  # atomic writes leave no temporary files
    run = tmp_path / "run"
    bench = ["bench", "--method", "no-avoid", "--trials", "1", "--duration", "0.5", "--out", str(run)]
    assert main(bench) == 0
    assert main(bench) == 2 and "--force" in capsys.readouterr().err
    assert main([*bench, "--force"]) == 0


def test_a_refused_training_leaves_no_folder(tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    bad = ["train", "--preset", "tiny", "--out", str(out), "--set", 'policy_overrides={"hidden": -3}']
    assert main(bad) == 2
    assert "Traceback" not in capsys.readouterr().err and not out.exists()


def test_the_label_comes_from_the_checkpoint(tmp_path: Path, capsys) -> None:
    ckpt = tmp_path / "zhang"
    save(build("zhang2025-cnn", height=24, width=32, pool=2, hidden=16), ckpt)
    base = ["bench", "--trials", "1", "--duration", "0.5"]
    assert main([*base, "--method", "fly360", "--checkpoint", str(ckpt), "--out", str(tmp_path / "a")]) == 2
    assert "disagrees" in capsys.readouterr().err and not (tmp_path / "a").exists()
    assert main([*base, "--method", "oracle", "--checkpoint", str(ckpt), "--out", str(tmp_path / "b")]) == 2
    assert "takes no checkpoint" in capsys.readouterr().err
    assert main([*base, "--checkpoint", str(ckpt), "--out", str(tmp_path / "c")]) == 0
    doc = json.loads((tmp_path / "c" / "results.json").read_text())
    assert doc["setting"]["method"] == "zhang2025-cnn" and len(doc["identity"]["checkpoint_sha256"]) == 16


def test_shipped_weights_are_found_by_name_from_any_folder(tmp_path: Path, monkeypatch) -> None:
    from fly360.bench.methods import resolve_method
    from fly360.shipped import weights_dir

    monkeypatch.chdir(tmp_path)
    assert resolve_method(None, "fly360") == ("fly360", str(weights_dir() / "fly360"))
    assert resolve_method(None, "fly360-free-yaw")[0] == "fly360-free-yaw"  # fly360's network, free yaw
    assert resolve_method("zhang2025-cnn", None) == ("zhang2025-cnn", str(weights_dir() / "zhang2025-cnn"))
    from fly360.deploy.cli import load_policy

    assert load_policy(None, fast=False, runtime="torch").name == "fly360"  # fly's default: the shipped fly360


def test_old_flag_names_still_work_and_say_the_new_one(tmp_path: Path, capsys) -> None:
    scene = tmp_path / "park.json"
    assert main([*SCENE, "--out", str(scene)]) == 0
    assert main(["render", str(scene), "--height", "8", "--backend", "torch", "--out", str(tmp_path / "d.npy")]) == 0
    assert "--backend is now --renderer" in capsys.readouterr().err
    parser = build_parser()
    fly = parser.parse_args(["fly", "--backend", "oracle", "--pano-height", "32"])
    assert (fly.depth, fly.depth_height) == ("oracle", 32)
    sitl = parser.parse_args(["sitl", "--obstacle-speed", "4", "--obstacle-radius", "0.2"])
    assert (sitl.speed, sitl.radius) == (4.0, 0.2)
    evaluation = parser.parse_args(["depth-eval", "--backend", "oracle", "--height", "32", "--out", "x"])
    assert (evaluation.depth, evaluation.depth_height) == ("oracle", 32)
    assert parser.parse_args(["train-depth", "--init", "w", "--out", "x"]).init == "w"
    assert "--pano-height" not in parser._subparsers._group_actions[0].choices["fly"].format_help()


def _fly360(*args: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "OMP_NUM_THREADS": "1"}
    return subprocess.Popen([sys.executable, "-m", "fly360.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)  # fmt: skip


def _wait_for(path: Path, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    end = time.monotonic() + timeout
    while not path.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < end, f"{path} never appeared"
        time.sleep(0.1)


@pytest.mark.slow
def test_sigint_during_a_bench_keeps_the_trials_flown(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = _fly360("bench", "--method", "oracle", "--trials", "2", "--duration", "120", "--out", str(out))
    end = time.monotonic() + 120
    while proc.poll() is None and time.monotonic() < end:  # the first line on stderr: the run has begun
        line = proc.stderr.readline()
        if "flying" in line:
            break
    time.sleep(3.0)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and "kept 2 trials" in stderr
    doc = json.loads((out / "results.json").read_text())
    assert doc["summary"]["complete"] is False and 0 < doc["summary"]["steps_flown"] < doc["summary"]["steps"]
    assert all(ep["steps"] == doc["summary"]["steps_flown"] for ep in doc["episodes"])


@pytest.mark.slow
def test_sigint_during_a_suite_then_resume_gives_the_uninterrupted_tables(tmp_path: Path) -> None:
    suite = ["bench", "--suite", "paper", "--tasks", "hover", "--methods", "no-avoid", "--trials", "1",
             "--duration", "4"]  # fmt: skip
    first = tmp_path / "first"
    proc = _fly360(*suite, "--out", str(first))
    _wait_for(first / "no-avoid" / "hover-park-k3-s2.5" / "results.json", proc)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and "--resume" in stderr
    partial = json.loads((first / "suite.json").read_text())
    assert partial["complete"] is False and 1 <= len(partial["runs"]) < 8
    assert "Incomplete" in (first / "tables.md").read_text()
    assert main([*suite, "--out", str(first)]) == 2  # an existing suite is not overwritten by accident
    assert main([*suite, "--out", str(first), "--resume"]) == 0
    assert main([*suite, "--out", str(tmp_path / "whole")]) == 0

    def rows(folder: Path) -> list[str]:
        return [line for line in (folder / "tables.md").read_text().splitlines() if line.startswith("|")]

    assert rows(first) == rows(tmp_path / "whole")
    assert json.loads((first / "suite.json").read_text())["complete"] is True
