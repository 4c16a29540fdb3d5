"""Reading a checkpoint directory (``config.json`` + ``model.safetensors``) with errors that name the problem.

Shared by the policy checkpoints (``fly360.policies.checkpoint``) and the depth network's
(``fly360.perception.panodepth``): each adds its own fields on top of the format and version checked here.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from torch import Tensor, nn

from fly360.errors import Fly360Error

WEIGHTS, CONFIG = "model.safetensors", "config.json"
# what to say when a directory of another fly360 format is given where this one was expected
OTHER_FORMATS = {
    "fly360-policy": "that is a policy checkpoint: give it to --checkpoint of a policy",
    "fly360-panodepth": "that is a panodepth depth checkpoint: give it to --depth-checkpoint",
}


def write_checkpoint(path: str | Path, module: nn.Module, config: dict[str, Any], what: str) -> Path:
    """Write ``module``'s weights and ``config`` (plain JSON values, with its ``format``) to the directory ``path``."""
    out = Path(path)
    out.mkdir(parents=True, exist_ok=True)
    try:
        text = json.dumps(config, indent=2, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise Fly360Error(f"{what} save: metadata must be plain JSON values: {exc}") from None
    tensors = {k: v.detach().cpu().contiguous() for k, v in module.state_dict().items()}
    save_file(tensors, str(out / WEIGHTS), metadata={"format": str(config["format"])})
    (out / CONFIG).write_text(text + "\n")
    return out


def read_config(path: str | Path, fmt: str, version: int, what: str, not_dir_hint: str = "") -> dict[str, Any]:
    """The parsed ``config.json`` of checkpoint directory ``path``, refused unless its format is ``fmt``/``version``.

    ``what`` names the kind of checkpoint in messages ("checkpoint", "panodepth checkpoint").
    """
    root = Path(path)
    if not root.is_dir():
        hint = f"; {not_dir_hint}" if not_dir_hint else ""
        raise Fly360Error(f"{what} {root}: not a directory (expected {WEIGHTS} and {CONFIG} inside{hint})")
    cfg_path = root / CONFIG
    if not cfg_path.is_file():
        raise Fly360Error(f"{what} {root}: missing {CONFIG}")
    try:
        config = json.loads(cfg_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise Fly360Error(f"{what} {cfg_path}: invalid JSON ({exc})") from None
    found = config.get("format") if isinstance(config, dict) else None
    if found != fmt:
        hint = f" ({OTHER_FORMATS[found]})" if found in OTHER_FORMATS else ""
        raise Fly360Error(f"{what} {cfg_path}: not a {fmt} config (field 'format' is {found!r}){hint}")
    if config.get("format_version") != version:
        raise Fly360Error(f"{what} {cfg_path}: unsupported format_version {config.get('format_version')!r}")
    return config


def read_weights(path: str | Path, expected: dict[str, Tensor], what: str, network: str) -> dict[str, Tensor]:
    """``model.safetensors`` of ``path``, refused unless its names, shapes and dtypes are ``expected``'s
    (a state dict of ``network``) and every float is finite."""
    w_path = Path(path) / WEIGHTS
    if not w_path.is_file():
        raise Fly360Error(f"{what} {path}: missing {WEIGHTS}")
    try:
        tensors = load_file(str(w_path))
    except (SafetensorError, OSError, ValueError, RuntimeError) as exc:
        raise Fly360Error(f"{what} {w_path}: corrupt or truncated safetensors file ({exc})") from None
    missing, unexpected = sorted(set(expected) - set(tensors)), sorted(set(tensors) - set(expected))
    if missing or unexpected:
        raise Fly360Error(
            f"{what} {w_path}: tensors do not match network {network!r}"
            f" (missing: {', '.join(missing[:5]) or '-'}; unexpected: {', '.join(unexpected[:5]) or '-'})"
        )
    for key, ref in expected.items():
        got = tensors[key]
        if got.shape != ref.shape or got.dtype != ref.dtype:
            raise Fly360Error(
                f"{what} {w_path}: tensor {key!r} is {got.dtype} {tuple(got.shape)}, "
                f"network {network!r} needs {ref.dtype} {tuple(ref.shape)}"
            )
        if got.is_floating_point() and not bool(torch.isfinite(got).all()):
            raise Fly360Error(f"{what} {w_path}: tensor {key!r} holds NaN or inf")
    return tensors
