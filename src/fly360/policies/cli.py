"""``fly360 policies`` (list the networks) and ``fly360 export`` (checkpoint -> ONNX)."""

from __future__ import annotations

import argparse
import json

from fly360.errors import Fly360Error
from fly360.flags import add_force
from fly360.policies.checkpoint import load
from fly360.policies.export import CHECK_TOLERANCE, check_onnx, export_onnx
from fly360.policies.registry import describe, list_policies
from fly360.runs.folders import atomic_file, check_output
from fly360.shipped import resolve_checkpoint


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("policies", help="list the policy networks with rig, input shape and parameter count")
    p.add_argument("--json", action="store_true", help="print one JSON document instead of a table")
    p.set_defaults(func=_policies)
    e = sub.add_parser("export", help="export one recurrent step of a policy checkpoint for onboard runtimes")
    e.add_argument("checkpoint", help="checkpoint folder (model.safetensors + config.json), or a shipped one's name")
    e.add_argument("--format", choices=["onnx"], default="onnx", help="output format (onnx)")
    e.add_argument("--out", required=True, help="output file, e.g. policy.onnx")
    add_force(e, "output file")
    e.add_argument("--check", action="store_true",
                   help="run the written graph in onnxruntime against the torch network over 16 recurrent steps; "
                   f"fail when they differ by more than {CHECK_TOLERANCE:.0e} (extra 'onnx')")  # fmt: skip
    e.set_defaults(func=_export)


def _policies(args: argparse.Namespace) -> int:
    rows = [describe(name) for name in list_policies()]
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(f"{'name':<15} {'rig':<9} {'input (C,H,W)':<15} {'params':>10}  description")
    for r in rows:
        shape = "x".join(map(str, r["depth_shape"]))
        print(f"{r['name']:<15} {r['input']['rig']:<9} {shape:<15} {r['parameters']:>10,}  {r['description']}")
    return 0


def _export(args: argparse.Namespace) -> int:
    out = check_output(args.out, force=args.force)
    if out.suffix != ".onnx":
        raise Fly360Error(f"--out {out}: an ONNX file must end in .onnx")
    model = load(resolve_checkpoint(args.checkpoint))
    with atomic_file(out) as tmp:  # a graph that fails --check is not left behind
        export_onnx(model, tmp)
        r = check_onnx(model, tmp) if args.check else None
    print(
        f"wrote {out} ({model.name}, inputs depth {list(model.spec.depth_shape)}, obs [10], state {model.state_names})"
    )
    if r is not None:
        print(
            f"check: onnxruntime vs torch over {r['steps']} recurrent steps (batch {r['batch']}): max |diff| action "
            f"{r['action_max_abs_diff']:.2e} (actions up to {r['action_max_abs']:.2f}), state "
            f"{r['state_max_abs_diff']:.2e}; tolerance {r['tolerance']:.0e}: ok"
        )
    return 0
