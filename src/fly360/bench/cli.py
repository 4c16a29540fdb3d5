"""``fly360 bench`` (one setting or a suite) and ``fly360 replay`` (video and trajectory plot of a run)."""

from __future__ import annotations

import argparse
import json
import math
import sys

from fly360.bench.methods import REFERENCES
from fly360.bench.suites import SUITES
from fly360.errors import Fly360Error
from fly360.flags import add_force, non_negative_float, non_negative_int, positive_float, positive_int
from fly360.perception.backends import BACKENDS as DEPTH_BACKENDS
from fly360.runs.folders import atomic_file, check_output
from fly360.shipped import POLICIES
from fly360.stopping import StopRequest
from fly360.tasks import ENVS, TASKS, TaskSpec


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="run the benchmark: one setting, or a suite (--suite)",
                       description="Run a method on hover / follow / film; all trials as one batch. Ctrl-C keeps "
                                   "the trials flown so far (marked incomplete).")  # fmt: skip
    p.add_argument("--method", default=None,
                   help=f"a reference ({', '.join(REFERENCES)}: no checkpoint) or a learned method "
                        f"({', '.join(POLICIES)}; default: the checkpoint's; without --checkpoint its shipped "
                        "weights)")  # fmt: skip
    p.add_argument("--checkpoint", default=None, help="policy checkpoint folder, or a shipped one's name (fly360)")
    p.add_argument("--task", default="hover", choices=TASKS, help="hover, follow or film (default hover)")
    p.add_argument("--env", default="park", choices=ENVS, help="procedural world (default park)")
    p.add_argument("--scene", default=None, metavar="FILE.json", help="a scene file instead of --env")
    p.add_argument("--objects", type=non_negative_int, default=None,
                   help="launched obstacles K (hover/film default 3, follow 2; 0 turns them off)")  # fmt: skip
    p.add_argument(
        "--offset",
        type=_offset,
        default=None,
        metavar="FORWARD[,LATERAL]",
        help="follow: the goal in the target's heading frame, metres ahead [and to the left] (default 5,0)",
    )
    p.add_argument("--speed", type=non_negative_float, default=None,
                   help="obstacle speed (hover, film) or target speed (follow), m/s")  # fmt: skip
    p.add_argument("--radius", type=positive_float, default=0.3, help="launched obstacle radius (m, default 0.3)")
    p.add_argument("--depth-noise", type=non_negative_float, default=0.0,
                   help="gamma: depth noise N(0, (gamma mean D)^2) (default 0)")  # fmt: skip
    p.add_argument("--trials", type=positive_int, default=10, help="trials per setting (default 10)")
    p.add_argument("--seed", type=non_negative_int, default=0, help="trial i plays world seed SEED+i (default 0)")
    p.add_argument("--duration", type=positive_float, default=None,
                   help="episode length in s (default 120; short for tests)")  # fmt: skip
    p.add_argument(
        "--depth",
        choices=DEPTH_BACKENDS,
        default=None,
        help="full RGB chain: render RGB, estimate depth with this backend, min-pool to the policy input",
    )
    p.add_argument("--depth-checkpoint", default=None, help="panodepth / unik3d weights (directory or hub id)")
    p.add_argument("--depth-height", type=positive_int, default=None,
                   help="ERP height the depth backend runs at (default: its own size, else the policy's)")  # fmt: skip
    p.add_argument("--oracle-noise", choices=("gaussian", "realistic"), default="gaussian",
                   help="--depth oracle: noise model (gaussian uses --depth-noise as gamma)")  # fmt: skip
    p.add_argument(
        "--suite",
        choices=[*SUITES, "runtime"],
        default=None,
        help="run a whole suite instead of one setting (runtime: P / D / C latency, needs --depth)",
    )
    p.add_argument("--steps", type=positive_int, default=90, help="runtime suite: control steps per scenario")
    p.add_argument("--camera", choices=("dual-fisheye", "erp"), default="dual-fisheye",
                   help="runtime suite: the camera rig perception starts from")  # fmt: skip
    p.add_argument("--checkpoints", default=None, help="suite: folder of checkpoint folders (one per method)")
    p.add_argument("--methods", default=None, help="suite: comma-separated subset of methods to run")
    p.add_argument("--tasks", default=None, help=f"suite: comma-separated subset of tasks ({', '.join(TASKS)})")
    p.add_argument(
        "--exact-policy",
        action="store_true",
        help="run a policy's fp32 network as trained (default: the deployment fast path, ~2x faster)",
    )
    p.add_argument("--plot", action="store_true", help="also draw the run's trajectory plot")
    p.add_argument("--out", required=True, help="output folder (refused if it holds results, unless --force)")
    p.add_argument(
        "--resume",
        action="store_true",
        help="suite: keep the settings already finished in --out with the same identity, run the rest",
    )
    add_force(p, "output folder")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (none either when not a terminal)")
    p.set_defaults(func=_bench)

    r = sub.add_parser("replay", help="video of one episode of a benchmark run (ERP depth + top-down view)")
    r.add_argument("run", help="run directory written by fly360 bench, or a fly log (fly360 fly --log) to plot")
    r.add_argument("--episode", type=non_negative_int, default=0, help="trial index (default 0)")
    r.add_argument("--out", required=True, help="video file (.mp4, or .gif), or .png for a top-down plot of the trial")
    r.add_argument("--stride", type=positive_int, default=1, help="use every n-th control step")
    r.add_argument("--max-frames", type=positive_int, default=None, help="stop after this many frames")
    r.add_argument("--plot", default=None, help="also write the run's trajectory plot to this PNG")
    add_force(r, "output file")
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
    from fly360.bench.methods import resolve_method
    from fly360.bench.protocol import Interrupted, Setting, run, save
    from fly360.bench.suites import run_suite

    chain = {"depth": args.depth, "depth_checkpoint": args.depth_checkpoint, "depth_height": args.depth_height}
    if args.suite == "runtime":
        check_output(args.out, folder=True, force=True)
        return _runtime(args)
    check_output(args.out, folder=True, force=args.force or (args.resume and args.suite is not None))
    if args.resume and args.suite is None:
        raise Fly360Error("--resume continues a suite (--suite); one setting is re-run with --force")
    progress = not args.no_progress
    what = "finishing this control step, then writing the trials flown so far"
    with StopRequest(what) as stop:
        if args.suite is not None:
            methods = [m.strip() for m in args.methods.split(",")] if args.methods else None
            tasks = [t.strip() for t in args.tasks.split(",")] if args.tasks else None
            doc = run_suite(args.suite, args.out, checkpoints=args.checkpoints, methods=methods, trials=args.trials,
                            seed=args.seed, duration=args.duration, fast_policy=not args.exact_policy,
                            oracle_noise=args.oracle_noise, tasks=tasks, resume=args.resume, progress=progress,
                            stop=stop, **chain)  # fmt: skip
            done = f"{len(doc['runs'])} settings in {doc['wall_s']:.1f} s -> {args.out}/tables.md"
            if stop:
                print(f"fly360 bench: {stop.signal}: kept {done}; the same command with --resume runs the rest",
                      file=sys.stderr)  # fmt: skip
                return stop.exit_code
            print(f"suite {args.suite}: {done}")
            return 0
        method, checkpoint = resolve_method(args.method, args.checkpoint)
        spec = TaskSpec(args.task, args.env, args.scene, args.objects, args.speed, args.radius,
                        120.0 if args.duration is None else args.duration, offset=args.offset)  # fmt: skip
        setting = Setting(spec.resolved(), method, checkpoint, args.trials, args.seed, args.depth_noise,
                          not args.exact_policy, oracle_noise=args.oracle_noise, **chain)  # fmt: skip
        try:
            result = run(setting, progress=progress, stop=stop, started=_say_flying)
        except Interrupted as exc:
            print(f"fly360 bench: {stop.signal}: {exc}", file=sys.stderr)
            return stop.exit_code
        path = save(result, args.out)
    if args.plot:
        from fly360.bench.replay import plot_run

        plot_run(args.out, f"{args.out}/trajectories.png")
    print(result.line())
    print(json.dumps({"results": str(path), **{k: result.summary[k] for k in ("sr", "ct", "successes", "trials")}}))
    if stop:
        s = result.summary
        print(f"fly360 bench: {stop.signal}: kept {s['trials']} trials of {s['steps_flown']}/{s['steps']} steps "
              f"in {path} (incomplete)", file=sys.stderr)  # fmt: skip
        return stop.exit_code
    return 0


def _say_flying(setting) -> None:
    print(f"fly360 bench: flying {setting.describe()}, {setting.trials} trials of {setting.spec.duration:g} s "
          "(Ctrl-C keeps the trials flown so far)", file=sys.stderr, flush=True)  # fmt: skip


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
    from fly360.bench.replay import plot_run, plot_trial, replay
    from fly360.deploy.log import is_fly_log, plot_fly_log

    check_output(args.out, force=args.force)
    if args.plot:
        check_output(args.plot, force=args.force, flag="--plot")
    with atomic_file(args.out) as tmp:
        if is_fly_log(args.run):  # a deployment log: timeline + trajectory picture (--out FILE.png)
            plot_fly_log(args.run, tmp)
        elif str(args.out).lower().endswith(".png"):  # one trial seen from above instead of a video
            plot_trial(args.run, args.episode, tmp)
        else:
            replay(args.run, args.episode, tmp, stride=args.stride, max_frames=args.max_frames)
    print(f"wrote {args.out}")
    if args.plot and not is_fly_log(args.run):
        with atomic_file(args.plot) as tmp:
            plot_run(args.run, tmp)
        print(f"wrote {args.plot}")
    return 0
