"""Trainer checkpoints: the policy (``fly360.policies.save``) plus optimiser and RNG state, never pickle.

Layout of ``RUN/checkpoint/``: ``policy/`` (model.safetensors + config.json), with ``ema_decay`` set also
``policy_ema/`` (the moving average of the weights, the same format), ``trainer.safetensors``
(AdamW moments and step counts as ``opt.<param index>.<key>``, torch RNG states as ``rng.*``) and
``trainer.json`` (iteration, optimiser hyper-parameters, elapsed time). A checkpoint is written to
``checkpoint.tmp`` and renamed over the previous one, so a run killed while saving keeps the last good one.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file
from torch.optim.swa_utils import AveragedModel

from fly360.errors import Fly360Error
from fly360.policies import Policy, save
from fly360.runs.checkpoint import atomic_directory, optimizer_tensors, restore_optimizer

CHECKPOINT_DIR = "checkpoint"
STATE_TENSORS, STATE_JSON = "trainer.safetensors", "trainer.json"
POLICY, POLICY_EMA = "policy", "policy_ema"


def save_checkpoint(
    run_dir: Path,
    policy: Policy,
    optimizer: torch.optim.Optimizer,
    info: dict[str, Any],
    ema: AveragedModel | None = None,
) -> Path:
    """Write the checkpoint of ``run_dir`` atomically; ``info`` (JSON) must hold at least ``iteration``."""
    final = run_dir / CHECKPOINT_DIR
    with atomic_directory(final) as tmp:
        tmp.mkdir(parents=True)
        save(policy, tmp / POLICY, iteration=int(info["iteration"]))
        if ema is not None:
            updates = int(ema.n_averaged)
            save(ema.module, tmp / POLICY_EMA, iteration=int(info["iteration"]), ema_updates=updates)
            info = {**info, "ema_updates": updates}
        sd = optimizer.state_dict()
        tensors = optimizer_tensors(sd)
        tensors["rng.torch_cpu"] = torch.get_rng_state()
        if torch.cuda.is_available() and torch.cuda.is_initialized():
            tensors["rng.torch_cuda"] = torch.cuda.get_rng_state()
        save_file(tensors, str(tmp / STATE_TENSORS))
        meta = {"format": "fly360-trainer", "format_version": 1, "param_groups": sd["param_groups"], **info}
        (tmp / STATE_JSON).write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    return final


def has_checkpoint(run_dir: Path) -> bool:
    return (run_dir / CHECKPOINT_DIR / STATE_JSON).is_file()


def load_same_network(policy: Policy, path: Path | str, what: str, fix: str) -> None:
    """Load the weights of the policy checkpoint at ``path`` into ``policy`` in place, refusing a checkpoint of
    another network (method or options); ``what`` names the checkpoint and ``fix`` says what to change."""
    from fly360.policies import load, read_config

    saved = read_config(path)
    if saved["method"] != policy.name or _as_json(saved["overrides"]) != _as_json(policy.overrides):
        raise Fly360Error(
            f"{what} holds {saved['method']!r} with {saved['overrides']}, this run builds "
            f"{policy.name!r} with {policy.overrides}: {fix}"
        )
    policy.load_state_dict(load(path).state_dict())


def _as_json(options: dict[str, Any]) -> Any:
    return json.loads(json.dumps(options))  # tuples and lists alike, as a checkpoint's config.json holds them


def load_checkpoint(
    run_dir: Path, policy: Policy, optimizer: torch.optim.Optimizer, ema: AveragedModel | None = None
) -> dict[str, Any]:
    """Restore ``policy``, ``optimizer`` (and ``ema``) in place from ``run_dir``'s checkpoint; returns its
    ``info``."""
    from fly360.policies import load

    ck = run_dir / CHECKPOINT_DIR
    if not has_checkpoint(run_dir):
        raise Fly360Error(f"{run_dir}: no checkpoint to resume from (start it without --resume)")
    try:
        meta = json.loads((ck / STATE_JSON).read_text())
    except json.JSONDecodeError as exc:
        raise Fly360Error(f"{ck / STATE_JSON}: invalid JSON ({exc})") from None
    fix = "use the run's own --method/--preset or a new --out"
    load_same_network(policy, ck / POLICY, f"{ck}: the checkpoint", fix)
    if ema is not None:
        if not (ck / POLICY_EMA).is_dir() or "ema_updates" not in meta:
            raise Fly360Error(f"{ck}: no {POLICY_EMA}/ (the run kept no weight average): resume without ema_decay")
        ema.module.load_state_dict(load(ck / POLICY_EMA).state_dict())
        ema.n_averaged.fill_(int(meta["ema_updates"]))
    tensors = load_file(str(ck / STATE_TENSORS))
    restore_optimizer(optimizer, tensors, meta["param_groups"], ck)
    torch.set_rng_state(tensors["rng.torch_cpu"])
    if "rng.torch_cuda" in tensors and torch.cuda.is_available():
        torch.cuda.set_rng_state(tensors["rng.torch_cuda"])
    return meta
