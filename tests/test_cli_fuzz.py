"""Every sub-command given malformed arguments ends with exit code 2 and one line on stderr, never a traceback.

Each example takes a sub-command's otherwise valid command line and spoils one thing: a value of the wrong type,
out of range or not a finite number, an unknown name, a missing, unreadable or corrupt input file, an output
path under a file, a missing required argument or an unknown flag.
"""

from __future__ import annotations

import contextlib
import io
import shutil
import string
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fly360.cli import main

# files every example may point at: (name, content); "afile" is a file where a folder is expected
FILES = {
    "afile": "a plain file",
    "corrupt.json": "{ not json",
    "empty.json": "",
    "wrong.json": '{"format": "fly360-scene", "version": 1, "primitives": "many"}',
    "ckpt/config.json": '{"format": "fly360-policy", "format_version": 1, "method": "nope"}',
    "ckpt-nan/config.json": "[1, 2",
    "object.json": "{}",  # valid JSON, but no scene and no checkpoint
    "run/results.json": '{"format": "something-else"}',
}

# sub-command -> (valid argv with {placeholders}, {flag: kind}); kinds pick the spoiled values
COMMANDS: dict[str, tuple[list[str], dict[str, str]]] = {
    "bench": (
        ["bench", "--method", "no-avoid", "--out", "{out}"],
        {
            "--trials": "posint",
            "--seed": "nonneg",
            "--objects": "nonneg",
            "--speed": "nonnegf",
            "--radius": "posf",
            "--duration": "posf",
            "--depth-noise": "nonnegf",
            "--task": "choice",
            "--env": "choice",
            "--suite": "choice",
            "--method": "name",
            "--checkpoint": "dir",
            "--scene": "file",
            "--offset": "word",
            "--depth": "choice",
            "--depth-height": "posint",
            "--out": "out",
        },
    ),
    "render": (
        ["render", "{scene}", "--out", "{out}.npy"],
        {
            "--height": "posint",
            "--width": "posint",
            "--max-range": "posf",
            "--rig": "choice",
            "--fov": "posf",
            "--renderer": "choice",
            "--position": "triple",
            "--out": "out",
            "--rgb": "out",
            "scene": "file",
        },
    ),
    "scene-generate": (
        ["scene", "generate", "--env", "park", "--out", "{out}.json"],
        {"--env": "choice", "--seed": "nonneg", "--density": "posf", "--option": "word", "--out": "out"},
    ),
    "scene-show": (["scene", "show", "{scene}", "--out", "{out}.png"], {"scene": "file", "--out": "out"}),
    "export": (
        ["export", "{ckpt}", "--out", "{out}.onnx"],
        {"checkpoint": "dir", "--format": "choice", "--out": "out"},
    ),
    "train": (
        ["train", "--preset", "tiny", "--out", "{out}"],
        {
            "--preset": "choice",
            "--seed": "nonneg",
            "--iterations": "posint",
            "--yaw": "choice",
            "--set": "word",
            "--init-from": "dir",
            "--method": "name",
            "--out": "out",
            "--stop-at": "posint",
        },
    ),
    "ship": (["ship", "{out}", "--out", "{out}-w"], {"run": "dir", "--weights": "choice"}),
    "plot": (["plot", "{out}"], {"run": "dir"}),
    "replay": (
        ["replay", "{tmp}/run", "--out", "{out}.mp4"],
        {"--episode": "nonneg", "--stride": "posint", "run": "dir", "--out": "out"},
    ),
    "demo": (
        ["demo", "--out", "{out}", "--trials", "0"],
        {
            "--trials": "nonneg",
            "--seed": "nonneg",
            "--env": "choice",
            "--duration": "posf",
            "--weights": "dir",
            "--out": "out",
        },
    ),
    "depth-eval": (
        ["depth-eval", "--depth", "oracle", "--out", "{out}"],
        {
            "--depth": "choice",
            "--worlds": "posint",
            "--views": "posint",
            "--depth-height": "posint",
            "--max-range": "posf",
            "--gamma": "nonnegf",
            "--noise": "choice",
            "--env": "choice",
            "--depth-checkpoint": "dir",
            "--out": "out",
        },
    ),
    "train-depth": (
        ["train-depth", "--preset", "tiny", "--out", "{out}"],
        {
            "--minutes": "posf",
            "--iterations": "posint",
            "--batch-size": "posint",
            "--lr": "posf",
            "--preset": "choice",
            "--init-from": "dir",
            "--out": "out",
        },
    ),
    "fly": (
        ["fly", "--duration", "1"],
        {
            "--checkpoint": "dir",
            "--rate": "posf",
            "--depth": "choice",
            "--runtime": "choice",
            "--layout": "choice",
            "--threads": "posint",
            "--max-speed": "posf",
            "--baud": "posint",
        },
    ),
    "sitl": (
        ["sitl", "--duration", "1"],
        {
            "--env": "choice",
            "--seed": "nonneg",
            "--port": "posint",
            "--speed": "nonnegf",
            "--radius": "posf",
            "--objects": "nonneg",
            "--autopilot": "choice",
            "--camera-size": "posint",
            "--scene": "file",
        },
    ),
    "policies": (["policies"], {}),
    "doctor": (["doctor"], {}),
}

words = st.text(alphabet=string.ascii_letters + "-_", min_size=1, max_size=12).filter(lambda w: not w.startswith("-"))
numbers = st.sampled_from(["nan", "inf", "-inf", "1e999", "0x10", "", "one", "1,5", "--"])
BAD = {
    "posint": st.one_of(words, numbers, st.integers(max_value=0).map(str), st.sampled_from(["1.5", "2e3"])),
    "nonneg": st.one_of(words, numbers, st.integers(max_value=-1).map(str), st.just("0.5")),
    "posf": st.one_of(words, numbers, st.sampled_from(["0", "-1", "-0.001", "-1e9"])),
    "nonnegf": st.one_of(words, numbers, st.sampled_from(["-1", "-0.5", "-1e-9"])),
    "choice": words.map(lambda w: "zz" + w),  # no choice starts with "zz"
    "name": words.map(lambda w: "no-such-" + w),
    "word": st.sampled_from(["", "=", "novalue", "a=", "nonsense=1", "x,y,z", "nan", "1,2,3"]),
    "triple": st.sampled_from(["nan", "x", "inf"]),
    "dir": st.sampled_from(["{tmp}/missing", "{tmp}/afile", "{tmp}/ckpt", "{tmp}/ckpt-nan", "{tmp}/afile/deeper"]),
    "file": st.sampled_from(
        [
            "{tmp}/missing.json",
            "{tmp}/corrupt.json",
            "{tmp}/empty.json",
            "{tmp}/wrong.json",
            "{tmp}/afile/x.json",
            "{tmp}",
            "{tmp}/object.json",
            "{tmp}/binary.json",
        ]
    ),  # fmt: skip
    "out": st.sampled_from(["{tmp}/afile/out", "{tmp}/afile/deeper/out.json", "{tmp}/afile"]),
}


@st.composite
def spoiled_command(draw) -> list[str]:
    name = draw(st.sampled_from(sorted(COMMANDS)))
    argv, flags = COMMANDS[name]
    how = draw(st.sampled_from(["value", "value", "value", "unknown-flag", "missing-value"] if flags else
                               ["unknown-flag"]))  # fmt: skip
    if how == "unknown-flag":
        return [*argv, "--" + draw(words).lower().lstrip("-_") + "-zz"]
    flag = draw(st.sampled_from(sorted(flags)))
    bad = draw(BAD[flags[flag]])
    if not flag.startswith("-"):  # a positional: replace it
        position = {"scene": 1, "checkpoint": 1, "run": 1}[flag] + (1 if argv[0] == "scene" else 0)
        return [*argv[:position], bad, *argv[position + 1 :]]
    rest = _without(argv, flag)
    if how == "missing-value":
        return [*rest, flag]
    if flags[flag] == "triple":
        return [*rest, flag, "0", "0", bad]
    return [*rest, flag, bad]


def _without(argv: list[str], flag: str) -> list[str]:
    if flag not in argv:
        return list(argv)
    i = argv.index(flag)
    return argv[:i] + argv[i + 2 :]


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("fuzz")
    for name, text in FILES.items():
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).write_text(text)
    (root / "binary.json").write_bytes(b"\xff\xfe\x00\x9c not text")  # unreadable as text
    assert main(["scene", "generate", "--env", "park", "--out", str(root / "park.json")]) == 0
    return root


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                  HealthCheck.too_slow])  # fmt: skip
@given(argv=spoiled_command())
def test_malformed_arguments_exit_2_with_one_line(inputs: Path, argv: list[str]) -> None:
    fill = {"tmp": inputs, "scene": inputs / "park.json", "ckpt": inputs / "ckpt", "out": inputs / "new" / "o"}
    argv = [a.format(**fill) for a in argv]
    shutil.rmtree(inputs / "new", ignore_errors=True)  # what an earlier failing example left
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse
            code = exc.code
    text = err.getvalue()
    assert code == 2, (argv, text)
    assert "Traceback" not in text, (argv, text)
    lines = [line for line in text.splitlines() if line.strip()]
    assert len(lines) == 1 and "error" in lines[0], (argv, text)
    assert not (inputs / "new").exists(), argv  # nothing written by a refused command
