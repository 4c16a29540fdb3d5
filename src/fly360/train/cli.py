"""``fly360 train`` and ``fly360 plot``: the trainer as a command-line tool (torchrun-aware)."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Any

from fly360.errors import Fly360Error
from fly360.flags import add_force, non_negative_int, positive_int
from fly360.runs.folders import check_output
from fly360.stopping import StopRequest
from fly360.train.config import DEVICES, PRESETS, YAW_STRATEGIES, TrainConfig, field_names, preset
from fly360.train.ship import WEIGHTS

# flags that map straight onto TrainConfig fields
EXPLICIT = ("method", "yaw", "seed", "device", "iterations", "init_from")


def parse_set(items: list[str]) -> dict[str, Any]:
    """``key=value`` pairs; values are read as JSON when they parse (numbers, lists, objects), else strings."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise Fly360Error(f"--set expects key=value, got {item!r}")
        if key not in field_names():
            raise Fly360Error(f"--set: unknown training option {key!r}; options: {', '.join(field_names())}")
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        out[key] = tuple(value) if isinstance(value, list) else value
    return out


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """The run's config: the preset plus the flags; on ``--resume`` the run's saved config plus the flags."""
    changes = {k: getattr(args, k) for k in EXPLICIT if getattr(args, k) is not None}
    changes.update(parse_set(args.set or []))
    saved_path = Path(args.out) / "config.json"
    if args.resume and saved_path.is_file() and args.preset is None:
        return TrainConfig.from_dict(json.loads(saved_path.read_text())).replace(**changes)
    method = changes.pop("method", "fly360")
    return preset(args.preset or "quick", method, **changes)


def _init_distributed(device: str) -> bool:
    """Join the ``torchrun`` process group when launched with several ranks."""
    if int(os.environ.get("WORLD_SIZE", "1")) <= 1:
        return False
    import torch
    import torch.distributed as dist

    backend = "nccl" if device == "cuda" else "gloo"
    if device == "cuda":
        torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
    dist.init_process_group(backend)
    return True


def cmd_train(args: argparse.Namespace) -> int:
    from fly360.train.distill import Distiller
    from fly360.train.trainer import Trainer

    check_output(args.out, folder=True, force=True)  # the trainer refuses an existing run without --resume
    cfg = config_from_args(args)
    distributed = _init_distributed(cfg.device)
    try:
        with StopRequest("finishing this iteration, then writing a checkpoint") as stop:
            trainer = (Distiller if cfg.trainer == "distill" else Trainer)(cfg, args.out, resume=args.resume)
            trainer.run(until=args.stop_at, progress=not args.no_progress, stop=stop)
        if trainer.rank == 0:
            val = trainer.last_val
            msg = f"iteration {trainer.iteration}/{cfg.iterations} in {trainer.elapsed / 60:.1f} min"
            if val:
                msg += f"; validation success {val['val_success']:.2f} (hover {val['val_success_hover']:.2f})"
            print(f"{msg}; run in {args.out} (checkpoint/, log.csv, loss.png)")
            if trainer.stopped_by:
                print(f"stopped by {trainer.stopped_by} with a checkpoint: add --resume to the same command to go on")
    finally:
        if distributed:
            import torch.distributed as dist

            dist.destroy_process_group()
    return (stop.exit_code or 1) if trainer.stopped_by else 0


def cmd_plot(args: argparse.Namespace) -> int:
    from fly360.runs.log import plot_comparison, plot_run

    if args.compare is not None:
        check_output(args.compare, force=args.force, flag="--compare")
        print(plot_comparison(args.runs, args.compare))
    elif len(args.runs) > 1:
        raise Fly360Error("several runs are drawn in one picture: give it a file name with --compare OUT.png")
    else:
        print(plot_run(args.runs[0]))
    return 0


def cmd_ship(args: argparse.Namespace) -> int:
    from fly360.train.ship import ship_run

    check_output(args.out, folder=True, force=args.force)
    dest = ship_run(args.run, args.out, allow_unfinished=args.allow_unfinished, weights=args.weights)
    info = json.loads((dest / "training.json").read_text())
    done = f"{info['iterations']} iterations, {info['wall_clock_min']} min, {info['weights']} weights"
    print(f"{dest}: {info['method']} ({info['yaw']} yaw), {done}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train a policy: through the differentiable simulator, or taught by the oracle")
    p.add_argument("--method", default=None, help="policy registry name (default fly360)")
    p.add_argument(
        "--preset",
        choices=PRESETS,
        default=None,
        help="paper (GPU), quick (2 CPU cores), distill (the oracle taught on 2 CPU cores), tiny (tests)",
    )
    p.add_argument("--yaw", choices=YAW_STRATEGIES, default=None, help="yaw strategy (default fixed-random)")
    p.add_argument("--seed", type=non_negative_int, default=None, help="run seed (default 0)")
    p.add_argument("--out", type=Path, required=True, help="run directory")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    p.add_argument("--device", choices=DEVICES, default=None, help="cpu (default) or cuda")
    p.add_argument("--iterations", type=positive_int, default=None, help="total gradient steps (sets the schedule)")
    p.add_argument("--init-from", dest="init_from", default=None, metavar="CHECKPOINT",
                   help="start from this policy checkpoint's weights (fine-tuning; same network)")  # fmt: skip
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="any TrainConfig field, e.g. batch_size=8")
    p.add_argument("--stop-at", type=positive_int, default=None, help="stop (with a checkpoint) after this iteration")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_train)
    q = sub.add_parser("plot", help="write loss.png (learning curves) for a training run directory")
    q.add_argument("runs", type=Path, nargs="+", metavar="run", help="training run directory (several with --compare)")
    q.add_argument("--compare", type=Path, default=None, metavar="OUT.png",
                   help="draw the validation curves of all the runs into this picture")  # fmt: skip
    add_force(q, "--compare picture")
    q.set_defaults(func=cmd_plot)
    s = sub.add_parser("ship", help="copy a finished run's policy and its provenance (training.json) to weights/")
    s.add_argument("run", type=Path, help="training run directory")
    s.add_argument("--out", type=Path, required=True, help="destination, e.g. weights/fly360")
    add_force(s, "checkpoint")
    s.add_argument("--allow-unfinished", action="store_true", help="ship a run that stopped before its schedule ended")
    s.add_argument("--weights", choices=WEIGHTS, default="auto",
                   help="last: the last step's weights; ema: their moving average (runs with ema_decay); "
                        "auto (default): the average where the run kept one")  # fmt: skip
    s.set_defaults(func=cmd_ship)
