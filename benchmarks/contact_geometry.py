"""How does a policy get hit in the benchmark? The drone's motion relative to the sphere at each contact.

    python benchmarks/contact_geometry.py weights/fly360 --seeds 0,1,2,3
    python benchmarks/contact_geometry.py weights/fly360 --seeds 100,110,120,130,140,150,160,170 --jobs 2
    python benchmarks/contact_geometry.py runs/X/checkpoint/policy --task hover --env park --objects 3 --speed 2.5

Runs the benchmark setting (``fly360.bench.protocol.run``, the same trials as ``fly360 bench``) for each seed
and looks at every contact onset (the first step of each run of in-collision steps). For the launched sphere
nearest to the drone there it reports the drone's velocity component along the sphere's direction of
flight ("along", m/s): about the drone's speed when it flees straight ahead of the sphere, about 0 when it
moves sideways out of its path, negative when it moves into it. Also the drone's speed, how many spheres
were within 2.5 m during the last second, and the distance from the hover point. A sphere thrown at
2.5 m/s catches a drone that flees at up to 2 m/s; a sideways step of half a metre clears it.

Then, throw by throw (every flight that ended within the trial): the share of throws that hit, by the drone's
speed when the sphere was thrown, by the elevation it came from and by the time into the trial (a recurrent
state that drifts over the benchmark's two minutes, far beyond the training rollouts, would show as a rate
rising with time). The benchmark aims each throw where the drone would be if it kept its velocity, so a
drone at rest gets throws dead on it and a moving one gets intercept courses that miss if it turns.
``--jobs N`` runs the seeds in N processes and pools them into the same figures as one process.
Ends with one JSON line (per-seed SR, contacts, CT, tracking error and mean speed; the same figures and SR's 95%
interval over all seeds' trials pooled, the median and shares of "along", and the per-throw rates).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from fly360.bench.metrics import contact_onsets, summarize
from fly360.bench.protocol import Run, Setting, run
from fly360.scene.primitives import PAD_POSITION
from fly360.tasks import TaskSpec
from fly360.tasks.episode import RATE  # Hz, the benchmark's control rate

NEAR = 2.5  # m: "another sphere near" within this distance
SPEED_BINS = (0.0, 0.25, 0.5, 1.0, 1.5, np.inf)  # m/s, drone speed at the throw
ELEVATION_BINS = (-90.0, 5.0, 15.0, 25.0, 90.0)  # degrees above the drone the sphere comes from
TIME_BINS = (0.0, 30.0, 60.0, 90.0, np.inf)  # s into the trial when the sphere was thrown


def contacts(result: Run) -> list[dict[str, float]]:
    """One row per contact onset of ``result`` (its recorded ``hit``, ``p``, ``v``, ``goal`` and ``obstacles``)."""
    rec = result.record
    p, v, goal, spheres = rec["p"], rec["v"], rec["goal"], rec["obstacles"]
    rows = []
    for t, b in zip(*np.nonzero(contact_onsets(rec["hit"])), strict=True):
        k = int(np.argmin(np.linalg.norm(spheres[t, b] - p[t, b], axis=-1)))
        back = max(t - 3, 0)
        sphere_v = (spheres[t, b, k] - spheres[back, b, k]) * RATE / max(t - back, 1)
        direction = sphere_v / max(float(np.linalg.norm(sphere_v)), 1e-9)
        last_second = slice(max(t - int(RATE), 0), t + 1)
        near = (np.linalg.norm(spheres[last_second, b] - p[last_second, b, None], axis=-1) < NEAR).sum(-1)
        rows.append({
            "trial": int(b), "t": float(t / RATE), "along": float(v[t, b] @ direction),
            "speed": float(np.linalg.norm(v[t, b])), "sphere_speed": float(np.linalg.norm(sphere_v)),
            "spheres_near": int(near.max()), "from_hover_point": float(np.linalg.norm(p[t, b] - goal[t, b])),
        })  # fmt: skip
    return rows


def throws(record: dict[str, np.ndarray]) -> list[dict[str, float]]:
    """One row per complete flight of a launched sphere in ``record`` (``p``, ``v``, ``obstacles``, ``hit``):
    when it was thrown, the drone's speed then, the elevation it came from, its closest approach (sampled per
    step) and whether it hit: whether the drone was in collision at a step of its flight while this sphere
    was the nearest one."""
    p, v, spheres, in_collision = record["p"], record["v"], record["obstacles"], record["hit"]
    parked = np.abs(spheres).max(-1) > PAD_POSITION / 10  # (T, B, K)
    rows = []
    for t0, b, k in zip(*np.nonzero(parked[:-1] & ~parked[1:]), strict=True):
        t0 += 1  # the first step in flight
        landed = np.nonzero(parked[t0:, b, k])[0]
        if len(landed) == 0:  # still flying when the trial ended
            continue
        flight = slice(t0, t0 + landed[0])
        gaps = np.linalg.norm(spheres[flight, b] - p[flight, b, None], axis=-1)  # (steps, K)
        hit = in_collision[flight, b] & (gaps.argmin(-1) == k)
        source = spheres[t0, b, k] - p[t0, b]
        rows.append({
            "trial": int(b), "t": float(t0 / RATE), "speed_at_throw": float(np.linalg.norm(v[t0, b])),
            "elevation": float(np.degrees(np.arcsin(source[2] / max(float(np.linalg.norm(source)), 1e-9)))),
            "closest": float(gaps[:, k].min()), "hit": bool(hit.any()),
        })  # fmt: skip
    return rows


def throw_rates(rows: list[dict[str, float]]) -> dict[str, object]:
    """Share of throws that hit, overall and by the drone's speed at the throw and the sphere's elevation."""
    if not rows:
        return {}
    hit = np.array([r["hit"] for r in rows])

    def by(name: str, edges: tuple[float, ...]) -> dict[str, list[float]]:
        x = np.array([r[name] for r in rows])
        out = {}
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            sel = (x >= lo) & (x < hi)
            if sel.any():
                out[f"{lo:g}-{hi:g}"] = [int(sel.sum()), round(float(hit[sel].mean()), 4)]
        return out

    return {"throws": len(rows), "throw_hit_rate": round(float(hit.mean()), 4),
            "by_speed_at_throw": by("speed_at_throw", SPEED_BINS),
            "by_elevation": by("elevation", ELEVATION_BINS), "by_time": by("t", TIME_BINS)}  # fmt: skip


def shares(rows: list[dict[str, float]]) -> dict[str, float]:
    """Median of "along" and of the drone's speed, and the shares of fleeing / sideways / into-the-path contacts."""
    if not rows:
        return {}
    along = np.array([r["along"] for r in rows])
    return {
        "along_median": round(float(np.median(along)), 3),
        "fleeing_share": round(float(np.mean(along > 1.0)), 3),
        "sideways_share": round(float(np.mean(abs(along) < 0.5)), 3),
        "into_share": round(float(np.mean(along < -0.5)), 3),
        "speed_median": round(float(np.median([r["speed"] for r in rows])), 3),
        "another_sphere_near_share": round(float(np.mean([r["spheres_near"] > 1 for r in rows])), 3),
    }  # fmt: skip


RUN_FIGURES = ("ct", "tracking_error", "mean_speed")  # per-trial means of the benchmark


def score_seed(setting: Setting) -> tuple[dict[str, float], list[dict], list, list, str]:
    """One seed's trials: its per-seed figures, its episodes, contact rows, throw rows and benchmark line."""
    result = run(setting)
    found = contacts(result)
    per_seed = {"seed": setting.seed, "successes": result.summary["successes"], "contacts": len(found),
                **{k: round(float(result.summary[k]), 4) for k in RUN_FIGURES}}  # fmt: skip
    return per_seed, result.episodes, found, throws(result.record), result.line()


def pooled_figures(episodes: list[dict]) -> dict[str, object]:
    """Successes, trials, SR's 95% interval and the per-trial means of ``RUN_FIGURES`` over every seed's trials
    (the benchmark's own ``summarize`` of the pooled episodes)."""
    summary = summarize(episodes)
    return {"successes": summary["successes"], "trials": summary["trials"],
            "sr_interval95": [round(summary["sr_low"], 3), round(summary["sr_high"], 3)],
            **{f"{k}_mean": round(float(summary[k]), 4) for k in RUN_FIGURES}}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint")
    ap.add_argument("--method", default="fly360")
    ap.add_argument("--seeds", default="0,1")
    ap.add_argument("--task", default="hover")
    ap.add_argument("--env", default="park")
    ap.add_argument("--objects", type=int, default=3)
    ap.add_argument("--speed", type=float, default=2.5)
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--jobs", type=int, default=1, help="seeds run in this many processes at once (one per core)")
    args = ap.parse_args()
    if args.jobs < 1:
        ap.error(f"--jobs must be at least 1, got {args.jobs}")
    spec = TaskSpec(args.task, args.env, objects=args.objects, speed=args.speed)
    settings = [Setting(spec, method=args.method, checkpoint=args.checkpoint, trials=args.trials, seed=int(s))
                for s in args.seeds.split(",")]  # fmt: skip
    per_seed, episodes, rows, flights = [], [], [], []
    with contextlib.ExitStack() as stack:
        mapper = map
        if args.jobs > 1:  # spawn: a forked child would inherit torch's and numba's thread pools mid-state
            spawn = multiprocessing.get_context("spawn")
            mapper = stack.enter_context(ProcessPoolExecutor(min(args.jobs, len(settings)), mp_context=spawn)).map
        for seed_figures, trials_of_seed, found, flown, line in mapper(score_seed, settings):
            per_seed.append(seed_figures)
            episodes += trials_of_seed
            rows += found
            flights += flown
            print(line, flush=True)
    summary = {"checkpoint": args.checkpoint, "setting": settings[0].label(), "per_seed": per_seed,
               **pooled_figures(episodes), "contacts": len(rows), **shares(rows), **throw_rates(flights)}  # fmt: skip
    low, high = summary["sr_interval95"]
    print(f"SR {summary['successes']}/{summary['trials']} over all seeds (95% interval {low:.0%}-{high:.0%}); "
          f"per trial CT {summary['ct_mean']:.3f} s, tracking error {summary['tracking_error_mean']:.2f} m, "
          f"speed {summary['mean_speed_mean']:.2f} m/s")  # fmt: skip
    if rows:
        print(f"{len(rows)} contacts: along the sphere's flight median {summary['along_median']:.2f} m/s, fleeing "
              f"(> 1 m/s) {summary['fleeing_share']:.0%}, sideways (|along| < 0.5) {summary['sideways_share']:.0%}, "
              f"into it (< -0.5) {summary['into_share']:.0%}; drone speed median {summary['speed_median']:.2f} m/s, "
              f"another sphere near in {summary['another_sphere_near_share']:.0%}")  # fmt: skip
    if flights:
        print(f"{summary['throws']} complete throws, {summary['throw_hit_rate']:.2%} of them hit")
        for title, key in (("the drone's speed at the throw (m/s)", "by_speed_at_throw"),
                           ("the elevation they came from (degrees)", "by_elevation"),
                           ("the time into the trial they were thrown (s)", "by_time")):  # fmt: skip
            print(f"  by {title}: " + ", ".join(f"{k}: {n} throws, {r:.2%}" for k, (n, r) in summary[key].items()))
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
