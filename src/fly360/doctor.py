"""``fly360 doctor``: what this installation runs on, in one screen (or ``--json``): versions, the CPU features
that change the numerics and speed (AVX-512, AVX2, bf16), numba and torch threads, the optional extras that are
installed, where the shipped weights are, and whether a GPU is visible. Paste it into a bug report."""

from __future__ import annotations

import argparse
import importlib.metadata
import importlib.util
import json
import platform
from typing import Any

# optional extras: (distribution, import name, what it enables)
EXTRAS = (
    ("onnxruntime", "onnxruntime", "export --check, fly --runtime onnx (extra 'onnx')"),
    ("onnx", "onnx", "fly360 export (extra 'onnx')"),
    ("mavsdk", "mavsdk", "fly --mavsdk (extra 'mavsdk')"),
    ("opencv-python-headless", "cv2", "camera: panorama sources (extra 'camera')"),
    ("transformers", "transformers", "the unik3d depth backend"),
    ("rerun-sdk", "rerun", "live visualisation"),
)
CORE = ("torch", "numpy", "numba", "safetensors", "gymnasium", "pymavlink", "matplotlib", "imageio", "tqdm")


def _version(dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def report() -> dict[str, Any]:
    """The facts ``fly360 doctor`` prints."""
    import numba
    import torch

    from fly360 import __version__
    from fly360.runs.provenance import machine
    from fly360.shipped import available, weights_dir

    host = machine()
    flags = set(host["cpu_flags"])
    return {
        "fly360": __version__,
        "python": platform.python_version(),
        "packages": {name: _version(name) for name in CORE},
        "cpu": host["cpu"],
        "cores": host["cores"],
        "cpu_features": {
            "avx512": "avx512f" in flags,
            "avx2": "avx2" in flags,
            "bf16": bool(flags & {"avx512_bf16", "amx_bf16"}),
            "flags": host["cpu_flags"],
        },
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "threads": {"torch": torch.get_num_threads(), "numba": numba.get_num_threads()},
        "extras": {
            dist: {"installed": importlib.util.find_spec(module) is not None, "version": _version(dist), "for": what}
            for dist, module, what in EXTRAS
        },
        "weights": {"folder": str(weights_dir()), "shipped": available()},
        "gpu": {
            "cuda": torch.cuda.is_available(),
            "devices": [torch.cuda.get_device_name(i) for i in range(torch.cuda.device_count())],
        },
    }


def _text(doc: dict[str, Any]) -> str:
    yes = {True: "yes", False: "no"}
    cpu = doc["cpu_features"]
    lines = [
        f"fly360 {doc['fly360']} on Python {doc['python']}",
        "packages: " + ", ".join(f"{k} {v or 'MISSING'}" for k, v in doc["packages"].items()),
        f"cpu: {doc['cpu']} ({doc['cores']} cores); AVX-512 {yes[cpu['avx512']]}, AVX2 {yes[cpu['avx2']]}, "
        f"bf16 {yes[cpu['bf16']]}; torch kernels {doc['torch_cpu_capability']}",
        f"threads: torch {doc['threads']['torch']}, numba {doc['threads']['numba']}",
        "extras:",
        *(
            f"  {name:24s} {(v['version'] or 'installed') if v['installed'] else 'not installed':14s} {v['for']}"
            for name, v in doc["extras"].items()
        ),
        f"weights: {doc['weights']['folder']} ({', '.join(doc['weights']['shipped']) or 'none'})",
        "gpu: " + (", ".join(doc["gpu"]["devices"]) if doc["gpu"]["cuda"] else "none visible"),
    ]
    return "\n".join(lines)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("doctor", help="versions, CPU features, threads, extras, weights and GPU of this install")
    p.add_argument("--json", action="store_true", help="print one JSON document instead of text")
    p.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    doc = report()
    print(json.dumps(doc, indent=1) if args.json else _text(doc))
    return 0
