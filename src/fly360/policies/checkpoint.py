"""Policy checkpoints: a directory with ``model.safetensors`` (weights) and ``config.json`` (how to rebuild).

Never pickle: weights are safetensors, the rest is JSON. ``load`` rebuilds the network from the registry
with the recorded overrides and refuses anything that does not match exactly (names, shapes, dtypes,
input spec), naming the file and the offending entry.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import torch

from fly360 import __version__
from fly360.errors import Fly360Error
from fly360.policies.base import Policy
from fly360.policies.registry import build
from fly360.runs import checkpoint as checkpoint_files

FORMAT = "fly360-policy"
FORMAT_VERSION = 1
WEIGHTS, CONFIG = checkpoint_files.WEIGHTS, checkpoint_files.CONFIG


def save(model: Policy, path: str | Path, *, preset: str | None = None, seed: int | None = None, **meta: Any) -> Path:
    """Write ``model`` to the directory ``path`` (created); extra ``meta`` must be JSON-serialisable."""
    if not model.name:
        raise Fly360Error("save: the model was not built by fly360.policies.build (no registry name)")
    config = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "method": model.name,
        "overrides": model.overrides,
        "input_spec": model.spec.to_dict(),
        "parameters": model.num_parameters(),
        "package_version": __version__,
        "preset": preset,
        "seed": seed,
        "meta": meta,
    }
    return checkpoint_files.write_checkpoint(path, model, config, "checkpoint")


def read_config(path: str | Path) -> dict[str, Any]:
    """The parsed and validated ``config.json`` of a checkpoint directory."""
    config = checkpoint_files.read_config(path, FORMAT, FORMAT_VERSION, "checkpoint")
    cfg_path = Path(path) / CONFIG
    for key, kind in (("method", str), ("overrides", dict), ("input_spec", dict)):
        if not isinstance(config.get(key), kind):
            raise Fly360Error(f"checkpoint {cfg_path}: field {key!r} missing or not a {kind.__name__}")
    return config


def label(path: str | Path) -> str:
    """The method a checkpoint is: its network's registry name, with ``-free-yaw`` when a panoramic network was
    trained with free yaw (``training.json``), as the paper's ``fly360-free-yaw`` ablation; forward-view
    networks fly free yaw by nature and keep their name."""
    config = read_config(path)
    method = str(config["method"])
    try:
        yaw = json.loads((Path(path) / "training.json").read_text()).get("yaw")
    except (OSError, json.JSONDecodeError, AttributeError):
        yaw = None
    forward_view = config["input_spec"].get("rig") == "pinhole"
    return f"{method}-free-yaw" if yaw == "free" and not forward_view and not method.endswith("-free-yaw") else method


def digest(path: str | Path) -> str:
    """The first 16 hex digits of the SHA-256 of a checkpoint's weights file: what the weights are, whatever
    folder they sit in (benchmark results record it; ``bench --resume`` compares it)."""
    h = hashlib.sha256()
    with open(Path(path) / WEIGHTS, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:16]


def load(path: str | Path, *, device: str | torch.device = "cpu") -> Policy:
    """Rebuild the network of a checkpoint directory and load its weights (model returned in eval mode)."""
    config = read_config(path)
    cfg_path = Path(path) / CONFIG
    try:
        model = build(config["method"], **config["overrides"])
    except Fly360Error as exc:
        raise Fly360Error(f"checkpoint {cfg_path}: {exc}") from None
    if model.spec.to_dict() != config["input_spec"]:
        raise Fly360Error(
            f"checkpoint {cfg_path}: input_spec {config['input_spec']} does not match the network "
            f"{config['method']!r} builds ({model.spec.to_dict()})"
        )
    model.load_state_dict(checkpoint_files.read_weights(path, model.state_dict(), "checkpoint", config["method"]))
    if config.get("parameters") not in (None, model.num_parameters()):
        raise Fly360Error(f"checkpoint {cfg_path}: parameter count {config['parameters']} does not match the network")
    return model.to(device).eval()
