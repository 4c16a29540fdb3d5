"""``fly360 depth-eval``: accuracy (AbsRel, RMSE, delta<1.25) and latency of a depth backend."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from fly360.perception.backends import BACKENDS
from fly360.perception.oracle import NOISE_MODELS
from fly360.scene.generators import EVAL_ENVS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("depth-eval", help="accuracy and latency of a depth backend on rendered RGB-D panoramas",
                       description="Render RGB-D ERP panoramas at random free poses of the evaluation worlds, "
                                   "estimate depth, report AbsRel / RMSE / delta<1.25 and latency.")  # fmt: skip
    p.add_argument("--backend", required=True, choices=BACKENDS)
    p.add_argument("--checkpoint", default=None, help="panodepth: checkpoint directory; unik3d: directory or hub id")
    p.add_argument("--env", default="park", choices=EVAL_ENVS)
    p.add_argument("--worlds", type=int, default=4, help="evaluation worlds (seeds SEED .. SEED+N-1)")
    p.add_argument("--views", type=int, default=8, help="panoramas per world")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--height", type=int, default=None, help="ERP height (width 2x; default: the backend's size or 128)")
    p.add_argument("--max-range", type=float, default=30.0, help="renderer far plane (m)")
    p.add_argument("--noise", choices=NOISE_MODELS, default="none", help="oracle: noise model")
    p.add_argument("--gamma", type=float, default=0.0, help="oracle gaussian: std = gamma * mean depth")
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", required=True, help="output folder (depth_eval.json, depth_eval.md, example.png)")
    p.set_defaults(func=_depth_eval)


def _depth_eval(args: argparse.Namespace) -> int:
    from fly360.perception.backends import backend_input_shape, make_backend
    from fly360.perception.evaluate import evaluate, markdown_table, write_report

    options = {"noise": args.noise, "gamma": args.gamma, "seed": args.seed, "max_range": args.max_range}
    backend = make_backend(args.backend, checkpoint=args.checkpoint, device=args.device,
                           **(options if args.backend == "oracle" else {}))  # fmt: skip
    height = args.height or (backend_input_shape(backend) or (128, 256))[0]
    out = Path(args.out)
    doc = evaluate(backend, env=args.env, worlds=args.worlds, views=args.views, seed=args.seed, height=height,
                   max_range=args.max_range, example=out / "example.png")  # fmt: skip
    doc["checkpoint"] = args.checkpoint
    if args.backend == "oracle":
        doc["noise"] = {"model": args.noise, "gamma": args.gamma}
    path = write_report(doc, out)
    print(markdown_table(doc))
    print(json.dumps({"results": str(path), **{k: round(v, 4) for k, v in doc["overall"].items()}}))
    return 0
