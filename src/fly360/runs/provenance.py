"""Where a result came from: the command, the commit, the date and the machine (CPU flags), for every
results JSON and shipped checkpoint.

The machine matters: closed-loop trials are chaotic, and the same fp32 network rounds differently on an AVX2
and an AVX-512 host, so the same benchmark seed can give other trials there (docs/benchmark.md).
"""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import torch

COMMAND: list[str] | None = None  # the ``fly360`` command line being run (set by ``fly360.cli.main``)
# the CPU features that change numerics or speed here (oneDNN picks its kernels by them)
CPU_FLAGS = ("avx2", "fma", "avx512f", "avx512bw", "avx512_vnni", "avx512_bf16", "amx_bf16", "amx_tile")


def git_commit(where: str | Path | None = None) -> str | None:
    """The checked-out commit of the repository holding ``where`` (default: this package), if any."""
    cwd = Path(where) if where is not None else Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        return None
    return out.stdout.strip() or None


def machine() -> dict[str, Any]:
    """CPU model and the flags of :data:`CPU_FLAGS` it has, core count, platform, torch version and threads."""
    model, flags = platform.processor() or "", set()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name" and not model:
                model = value.strip()
            elif key.strip() == "flags":
                flags = set(value.split())
                break
    except OSError:  # not Linux
        pass
    return {
        "cpu": model,
        "cpu_flags": [f for f in CPU_FLAGS if f in flags],
        "cores": os.cpu_count(),
        "platform": platform.platform(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
    }


def provenance(command: list[str] | None = None) -> dict[str, Any]:
    """The record written beside a result: command line (``command``, else the ``fly360`` command being run, else
    the process's), commit, UTC date and machine."""
    argv = command or COMMAND or sys.argv
    return {
        "command": " ".join([Path(argv[0]).name, *argv[1:]]) if argv else "",
        "commit": git_commit(),
        "date_utc": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "machine": machine(),
    }
