"""``fly360 bench`` (one setting or a suite) and ``fly360 replay`` (video and trajectory plot of a run)."""

from __future__ import annotations

import argparse
import json
import math

from fly360.bench.methods import REFERENCES
from fly360.bench.suites import SUITES
from fly360.errors import Fly360Error
from fly360.perception.backends import BACKENDS as DEPTH_BACKENDS
from fly360.tasks import ENVS, TASKS, TaskSpec


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="run the benchmark: one setting, or a suite (--suite)",
                       description="Run a method on hover / follow / film; all trials as one batch.")  # fmt: skip
    p.add_argument("--method", default=None, help=f"label of the method ({', '.join(REFERENCES)} need no checkpoint)")
    p.add_argument("--checkpoint", default=None, help="policy checkpoint directory (for a learned method)")
    p.add_argument("--task", default="hover", help=f"one of {', '.join(TASKS)}")
    p.add_argument("--env", default="park", help=f"world: one of {', '.join(ENVS)}")
    p.add_argument("--scene", default=None, metavar="FILE.json", help="a scene file instead of --env")
    p.add_argument("--objects", type=int, default=None,
                   help="launched obstacles K (hover/film default 3, follow 2; 0 turns them off)")  # fmt: skip
    p.add_argument(
        "--offset",
        type=_offset,
        default=None,
        metavar="FORWARD[,LATERAL]",
        help="follow: the goal in the target's heading frame, metres ahead [and to the left] (default 5,0)",
    )
    p.add_argument("--speed", type=float, default=None, help="obstacle speed (hover, film) or target speed (follow)")
    p.add_argument("--radius", type=float, default=0.3, help="launched obstacle radius (m)")
    p.add_argument("--depth-noise", type=float, default=0.0, help="gamma: depth noise N(0, (gamma mean D)^2)")
    p.add_argument("--trials", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=float, default=None, help="episode length in s (default 120; short for tests)")
    p.add_argument(
        "--depth",
        choices=DEPTH_BACKENDS,
        default=None,
        help="full RGB chain: render RGB, estimate depth with this backend, min-pool to the policy input",
    )
    p.add_argument("--depth-checkpoint", default=None, help="panodepth / unik3d weights (directory or hub id)")
    p.add_argument(
        "--depth-height",
        type=int,
        default=None,
        help="ERP height the depth backend runs at (default: its own size, else the policy's)",
    )
    p.add_argument(
        "--oracle-noise",
        choices=("gaussian", "realistic"),
        default="gaussian",
        help="--depth oracle: noise model (gaussian uses --depth-noise as gamma)",
    )
    p.add_argument(
        "--suite",
        choices=[*SUITES, "runtime"],
        default=None,
        help="run a whole suite instead of one setting (runtime: P / D / C latency, needs --depth)",
    )
    p.add_argument("--steps", type=int, default=90, help="runtime suite: control steps per scenario")
    p.add_argument(
        "--camera",
        choices=("dual-fisheye", "erp"),
        default="dual-fisheye",
        help="runtime suite: the camera rig perception starts from",
    )
    p.add_argument("--checkpoints", default=None, help="suite: folder of checkpoint directories (one per method)")
    p.add_argument("--methods", default=None, help="suite: comma-separated subset of methods to run")
    p.add_argument("--tasks", default=None, help=f"suite: comma-separated subset of tasks ({', '.join(TASKS)})")
    p.add_argument(
        "--exact-policy",
        action="store_true",
        help="run a policy's fp32 network as trained (default: the deployment fast path, ~2x faster)",
    )
    p.add_argument("--plot", action="store_true", help="also draw the run's trajectory plot")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=_bench)

    r = sub.add_parser("replay", help="video of one episode of a benchmark run (ERP depth + top-down view)")
    r.add_argument("run", help="run directory written by fly360 bench, or a fly log (fly360 fly --log) to plot")
    r.add_argument("--episode", type=int, default=0, help="trial index")
    r.add_argument("--out", required=True, help="video file (.mp4, or .gif), or .png for a top-down plot of the trial")
    r.add_argument("--stride", type=int, default=1, help="use every n-th control step")
    r.add_argument("--max-frames", type=int, default=None, help="stop after this many frames")
    r.add_argument("--plot", default=None, help="also write the run's trajectory plot to this PNG")
    r.set_defaults(func=_replay)


def _offset(text: str) -> tuple[float, float]:
    """``--offset 5`` or ``--offset 5,-1.5``: (forward, lateral) metres."""
    parts = [x.strip() for x in text.split(",")]
    try:
        values = [float(x) for x in parts]
    except ValueError:
        values = []
    if len(values) not in (1, 2) or not all(math.isfinite(x) for x in values):
        raise argparse.ArgumentTypeError(f"expected FORWARD or FORWARD,LATERAL in metres, got {text!r}")
    return (values[0], values[1] if len(values) == 2 else 0.0)


def _bench(args: argparse.Namespace) -> int:
    from fly360.bench.protocol import Setting, run, save
    from fly360.bench.suites import run_suite

    chain = {"depth": args.depth, "depth_checkpoint": args.depth_checkpoint, "depth_height": args.depth_height}
    if args.suite == "runtime":
        return _runtime(args)
    if args.suite is not None:
        methods = [m.strip() for m in args.methods.split(",")] if args.methods else None
        tasks = [t.strip() for t in args.tasks.split(",")] if args.tasks else None
        doc = run_suite(args.suite, args.out, checkpoints=args.checkpoints, methods=methods, trials=args.trials,
                        seed=args.seed, duration=args.duration, fast_policy=not args.exact_policy,
                        oracle_noise=args.oracle_noise, tasks=tasks, **chain)  # fmt: skip
        print(f"suite {args.suite}: {len(doc['runs'])} runs in {doc['wall_s']:.1f} s -> {args.out}/tables.md")
        return 0
    if args.method is None:
        raise Fly360Error("--method is required (or --suite)")
    spec = TaskSpec(args.task, args.env, args.scene, args.objects, args.speed, args.radius,
                    120.0 if args.duration is None else args.duration, offset=args.offset)  # fmt: skip
    setting = Setting(spec.resolved(), args.method, args.checkpoint, args.trials, args.seed, args.depth_noise,
                      not args.exact_policy, oracle_noise=args.oracle_noise, **chain)  # fmt: skip
    result = run(setting)
    path = save(result, args.out)
    if args.plot:
        from fly360.bench.replay import plot_run

        plot_run(args.out, f"{args.out}/trajectories.png")
    print(result.line())
    print(json.dumps({"results": str(path), **{k: result.summary[k] for k in ("sr", "ct", "successes", "trials")}}))
    return 0


def _runtime(args: argparse.Namespace) -> int:
    from fly360.bench.runtime import measure_runtime, runtime_table, write_runtime

    if args.method is None or args.checkpoint is None or args.depth is None:
        raise Fly360Error("--suite runtime needs --method, --checkpoint (an ERP policy) and --depth BACKEND")
    doc = measure_runtime(args.method, args.checkpoint, depth=args.depth, depth_checkpoint=args.depth_checkpoint,
                          depth_height=args.depth_height, camera=args.camera, steps=args.steps, seed=args.seed,
                          fast=not args.exact_policy)  # fmt: skip
    path = write_runtime(doc, args.out)
    print(runtime_table(doc))
    print(json.dumps({"results": str(path)}))
    return 0


def _replay(args: argparse.Namespace) -> int:
    from fly360.bench.replay import plot_run, replay
    from fly360.deploy.log import is_fly_log, plot_fly_log

    if is_fly_log(args.run):  # a deployment log: timeline + trajectory picture (--out FILE.png)
        print(f"wrote {plot_fly_log(args.run, args.out)}")
        return 0

    if str(args.out).lower().endswith(".png"):  # one trial seen from above instead of a video
        from fly360.bench.replay import plot_trial

        print(f"wrote {plot_trial(args.run, args.episode, args.out)}")
        return 0
    path = replay(args.run, args.episode, args.out, stride=args.stride, max_frames=args.max_frames)
    print(f"wrote {path}")
    if args.plot:
        print(f"wrote {plot_run(args.run, args.plot)}")
    return 0
