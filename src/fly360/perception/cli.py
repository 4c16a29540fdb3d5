"""``fly360 depth-eval``: accuracy (AbsRel, RMSE, delta<1.25) and latency of a depth backend."""

from __future__ import annotations

import argparse
import json

from fly360.errors import Fly360Error
from fly360.flags import add_force, alias, non_negative_float, non_negative_int, positive_float, positive_int
from fly360.perception.backends import BACKENDS
from fly360.perception.oracle import NOISE_MODELS
from fly360.runs.folders import check_output
from fly360.scene.generators import EVAL_ENVS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("depth-eval", help="accuracy and latency of a depth backend on rendered RGB-D panoramas",
                       description="Render RGB-D ERP panoramas at random free poses of the evaluation worlds, "
                                   "estimate depth, report AbsRel / RMSE / delta<1.25 and latency.")  # fmt: skip
    depth = p.add_argument("--depth", choices=BACKENDS, default=None, help="the depth backend to evaluate (required)")
    alias(p, "--backend", depth)
    weights = p.add_argument("--depth-checkpoint", default=None,
                             help="panodepth: checkpoint folder; unik3d: folder or hub id")  # fmt: skip
    alias(p, "--checkpoint", weights)
    p.add_argument("--env", default="park", choices=EVAL_ENVS, help="evaluation world (default park)")
    p.add_argument("--worlds", type=positive_int, default=4, help="evaluation worlds (seeds SEED .. SEED+N-1)")
    p.add_argument("--views", type=positive_int, default=8, help="panoramas per world")
    p.add_argument("--seed", type=non_negative_int, default=0, help="first world seed (default 0)")
    height = p.add_argument(
        "--depth-height",
        type=positive_int,
        default=None,
        help="ERP height the backend runs at (width 2x; default: the backend's size or 128)",
    )
    alias(p, "--height", height)
    p.add_argument("--max-range", type=positive_float, default=30.0, help="renderer far plane (m)")
    p.add_argument("--noise", choices=NOISE_MODELS, default="none", help="oracle: noise model")
    p.add_argument("--gamma", type=non_negative_float, default=0.0, help="oracle gaussian: std = gamma * mean depth")
    p.add_argument("--device", default="cpu", choices=("cpu", "cuda"), help="where the backend runs (default cpu)")
    p.add_argument("--out", required=True, help="output folder (depth_eval.json, depth_eval.md, example.png)")
    add_force(p, "output folder")
    p.set_defaults(func=_depth_eval)


def _depth_eval(args: argparse.Namespace) -> int:
    from fly360.perception.backends import backend_input_shape, make_backend
    from fly360.perception.evaluate import evaluate, markdown_table, write_report

    if args.depth is None:
        raise Fly360Error(f"--depth is required: the backend to evaluate, one of {', '.join(BACKENDS)}")
    out = check_output(args.out, folder=True, force=args.force)
    options = {"noise": args.noise, "gamma": args.gamma, "seed": args.seed, "max_range": args.max_range}
    backend = make_backend(args.depth, checkpoint=args.depth_checkpoint, device=args.device,
                           **(options if args.depth == "oracle" else {}))  # fmt: skip
    height = args.depth_height or (backend_input_shape(backend) or (128, 256))[0]
    doc = evaluate(backend, env=args.env, worlds=args.worlds, views=args.views, seed=args.seed, height=height,
                   max_range=args.max_range, example=out / "example.png")  # fmt: skip
    doc["checkpoint"] = args.depth_checkpoint
    if args.depth == "oracle":
        doc["noise"] = {"model": args.noise, "gamma": args.gamma}
    path = write_report(doc, out)
    print(markdown_table(doc))
    print(json.dumps({"results": str(path), **{k: round(v, 4) for k, v in doc["overall"].items()}}))
    return 0
