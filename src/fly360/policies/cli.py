"""``fly360 policies`` (list the networks) and ``fly360 export`` (checkpoint -> ONNX)."""

from __future__ import annotations

import argparse
import json

from fly360.policies.checkpoint import load
from fly360.policies.export import export_onnx
from fly360.policies.registry import describe, list_policies


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("policies", help="list the policy networks with rig, input shape and parameter count")
    p.add_argument("--json", action="store_true", help="print one JSON document instead of a table")
    p.set_defaults(func=_policies)
    e = sub.add_parser("export", help="export one recurrent step of a policy checkpoint for onboard runtimes")
    e.add_argument("checkpoint", help="checkpoint directory (model.safetensors + config.json)")
    e.add_argument("--format", choices=["onnx"], default="onnx")
    e.add_argument("--out", required=True, help="output file, e.g. policy.onnx")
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
    model = load(args.checkpoint)
    out = export_onnx(model, args.out)
    print(
        f"wrote {out} ({model.name}, inputs depth {list(model.spec.depth_shape)}, obs [10], state {model.state_names})"
    )
    return 0
