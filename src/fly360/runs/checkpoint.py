"""Checkpoint directories (``config.json`` + ``model.safetensors``) and resumable run state, never pickle.

Shared by the policy checkpoints (``fly360.policies.checkpoint``), the depth network's
(``fly360.perception.panodepth``) and both trainers (``fly360.train``, ``fly360.perception.train_depth``):
reading and writing a weights directory with errors that name the problem, writing a directory atomically,
and an optimiser's state as safetensors entries.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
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


@contextmanager
def atomic_directory(final: Path) -> Iterator[Path]:
    """Yield the path ``FINAL.tmp`` (absent: the caller creates it) to write a directory into; when the block
    ends without an error it replaces ``final`` (:func:`replace_directory`), after an error it is removed and
    ``final`` is left as it was."""
    tmp = final.with_name(f"{final.name}.tmp")
    if tmp.exists():  # left by a killed writer
        shutil.rmtree(tmp)
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    replace_directory(tmp, final)


def replace_directory(tmp: Path, final: Path) -> Path:
    """Put the fully written directory ``tmp`` in place of ``final`` so a reader never sees a half-written one
    (a killed run keeps the previous checkpoint, or the new one)."""
    if final.exists():
        old = final.with_name(f"{final.name}.old")
        if old.exists():
            shutil.rmtree(old)
        final.rename(old)
        tmp.rename(final)
        shutil.rmtree(old)
    else:
        tmp.rename(final)
    return final


def optimizer_tensors(state_dict: dict[str, Any]) -> dict[str, torch.Tensor]:
    """An optimiser ``state_dict()``'s per-parameter state as safetensors entries ``opt.<param index>.<key>``."""
    return {
        f"opt.{idx}.{key}": torch.as_tensor(value).detach().cpu().contiguous()
        for idx, st in state_dict["state"].items()
        for key, value in st.items()
    }


def restore_optimizer(
    optimizer: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], param_groups: list, ck: Path
) -> None:
    """Load the ``opt.*`` entries of ``tensors`` (other entries are ignored) and ``param_groups`` into
    ``optimizer``; state that does not fit its parameters is a clear error naming the checkpoint ``ck``."""
    state: dict[int, dict[str, torch.Tensor]] = {}
    for name, value in tensors.items():
        if name.startswith("opt."):
            _, idx, key = name.split(".", 2)
            state.setdefault(int(idx), {})[key] = value
    try:
        optimizer.load_state_dict({"state": state, "param_groups": param_groups})
    except (ValueError, KeyError) as exc:
        raise Fly360Error(f"{ck}: optimiser state does not fit this network ({exc}): use a new --out") from None


def check_resumable(saved: dict[str, Any], new: dict[str, Any], resumable: Iterable[str], run_dir: Path) -> None:
    """Refuse to resume ``run_dir`` with options (other than ``resumable`` ones) that differ from its own."""
    allowed = set(resumable)
    diff = [k for k in saved if k not in allowed and saved[k] != new.get(k)]
    if diff:
        detail = "; ".join(f"{k}: run has {saved[k]!r}, now {new.get(k)!r}" for k in diff[:6])
        raise Fly360Error(
            f"cannot resume {run_dir} with different options ({detail}): resume with the run's own options "
            f"(just --resume --out {run_dir}) or start a new run with another --out"
        )
