"""The shipped weights: package data of ``fly360`` (``fly360/weights/NAME/``), found through
:mod:`importlib.resources` so that ``demo``, ``fly`` and ``bench --checkpoint fly360`` work from any folder and
from an installed wheel. ``weights/README.md`` documents each checkpoint and its provenance."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from fly360.errors import Fly360Error

POLICIES = ("fly360", "fly360-planar", "fly360-free-yaw", "zhang2025-cnn", "vit-lstm", "cube6", "fisheye4")


def weights_dir() -> Path:
    """The folder of the shipped checkpoints inside the installed package."""
    return Path(str(resources.files("fly360") / "weights"))


def shipped(name: str) -> Path:
    """The shipped checkpoint ``name`` (a folder with ``config.json`` and ``model.safetensors``)."""
    path = weights_dir() / name
    if not (path / "config.json").is_file():
        have = ", ".join(available()) or "-"
        raise Fly360Error(f"no shipped checkpoint {name!r} in {weights_dir()} (shipped: {have})")
    return path


def resolve_checkpoint(text: str | Path) -> Path:
    """A checkpoint argument: an existing path as given, else the name of a shipped checkpoint.

    ``weights/fly360`` (the source checkout's folder) and ``fly360`` both find the shipped policy."""
    path = Path(text)
    if path.exists():
        return path
    name = path.name if path.parent == Path("weights") else str(text)
    if "/" not in name and (weights_dir() / name / "config.json").is_file():
        return weights_dir() / name
    raise Fly360Error(f"checkpoint {text}: no such folder, nor a shipped checkpoint "
                      f"(shipped: {', '.join(available())})")  # fmt: skip


def available() -> list[str]:
    """Names of the shipped checkpoints."""
    root = weights_dir()
    return sorted(p.name for p in root.iterdir() if (p / "config.json").is_file()) if root.is_dir() else []
