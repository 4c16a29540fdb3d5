"""Does a policy dodge a sphere thrown at it from every direction alike? Hit rate per throw azimuth.

    python benchmarks/dodge_directions.py weights/fly360
    python benchmarks/dodge_directions.py runs/fly360/checkpoint/policy --speed 5 --reps 16

A drone hovers at 1.5 m over open ground (no other obstacle), heading at a random yaw, simulator randomisation
off. With ``--env park`` (or another benchmark env) it hovers instead at the hover points of the benchmark's
worlds of ``--world-seed`` (throw i in world i mod 10, among its trees or buildings), and ``--randomize`` turns
on the benchmark's simulator randomisation (wind, disturbances, dt jitter): the benchmark's conditions with one
sphere at a time. After one second of settling, one sphere of 0.3 m is thrown straight at it from ``--distance`` m,
from an azimuth relative to the heading on a 30-degree grid (+-5 degrees jitter) and an elevation of 0-30 degrees,
and flies on for twice that distance (the benchmark's launcher: 8 m to the aim point, 16 m in all).
A throw is a hit when the centres come closer than 0.45 m (sphere + drone radius). A heading-independent
policy has the same hit rate in every row; ``no-avoid`` (``--method no-avoid``) shows the rate of a drone that
does not react. ``--env train`` hovers at a spawn point of ten ``train`` worlds (density 0.75, the middle of the
training range, seeds 10 * world-seed + i): does the policy dodge among the clutter it was trained in? Then, for
the hits and the misses apart: the hit rate of low throws (under 12 degrees, seen against what stands around
the drone) and of higher ones, and the drone's step out of the sphere's line at its closest approach (its
offset from where it was at the throw, square to the throw, horizontal and vertical). The same flight is then
repeated with nothing thrown: a policy that is missed because it keeps moving about, whatever it sees, moves as
much there (mean speed, largest distance from the hover point).
This diagnostic found the encoder-init problem (docs/experiments.md, "He initialisation of the encoder"). Ends with one
JSON line.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
from dataclasses import dataclass

import numpy as np
import torch

from fly360.control import GoalTracker, PolicyController, RenderSettings, Situation
from fly360.policies import load
from fly360.scene.generators import generate
from fly360.scene.primitives import Scene, SceneBatch
from fly360.sim import SimConfig, reset, sample_dt, step
from fly360.sim.obstacles import add_spheres, set_spheres
from fly360.tasks.episode import TaskBatch
from fly360.tasks.spec import ENVS, TaskSpec

DT = 1.0 / 15.0
HIT = 0.45  # m, sphere radius 0.3 + drone radius 0.15
LOW = math.radians(12.0)  # throws below this elevation are "low"
TRAIN_DENSITY = 0.75  # --env train: the middle of TrainConfig.world_density


@dataclass(frozen=True)
class Flights:
    """One call of :func:`fly`: per throw (n = grid azimuths x reps, grid-major) and over all steps."""

    grid: torch.Tensor  # (G,) azimuth grid, degrees
    hit: torch.Tensor  # (n,) bool
    closest: torch.Tensor  # (n,) m, closest approach of the centres
    elevation: torch.Tensor  # (n,) rad, where the sphere came from
    sidestep: torch.Tensor  # (n, 2) m, horizontal and vertical step out of the sphere's line at closest approach
    mean_speed: float  # m/s over every step of every flight
    max_offset: float  # m, largest distance from the hover point

    def by_azimuth(self, x: torch.Tensor) -> torch.Tensor:
        return x.float().reshape(len(self.grid), -1).mean(1)


def throws(reps: int, seed: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Grid azimuths (deg) and per-throw azimuth, elevation (rad, relative to heading) and heading yaw."""
    grid = torch.arange(0.0, 360.0, 30.0)
    g = torch.Generator().manual_seed(seed)
    n = len(grid) * reps
    az = torch.deg2rad(grid.repeat_interleave(reps) + 10.0 * (torch.rand(n, generator=g) - 0.5))
    el = torch.deg2rad(30.0 * torch.rand(n, generator=g))
    yaw = 2.0 * math.pi * torch.rand(n, generator=g)
    return grid, az, el, yaw


def hover_worlds(env: str | None, world_seed: int, n: int) -> tuple[list[Scene], torch.Tensor]:
    """``n`` worlds and hover points: open ground at 1.5 m, the benchmark's hover trials of ``env`` in turn, or
    (``env="train"``) the first spawn point of ten training worlds in turn (from seed ``10 * world_seed`` on,
    passing over any world without a free point)."""
    if env is None:
        return [Scene()] * n, torch.tensor([[0.0, 0.0, 1.5]]).repeat(n, 1)
    if env == "train":
        seeds = itertools.count(10 * world_seed)
        candidates = (generate("train", s, TRAIN_DENSITY, spawn_count=1) for s in seeds)
        train = list(itertools.islice((w for w in candidates if w.spawn_points), 10))
        starts = torch.tensor(np.array([w.spawn_points[0] for w in train]), dtype=torch.float32)
        return [train[i % 10] for i in range(n)], starts[torch.arange(n) % 10]
    trials = TaskBatch(TaskSpec("hover", env=env, objects=0), 10, world_seed)
    starts = torch.tensor(np.array([lay.start for lay in trials.layouts]), dtype=torch.float32)
    return [trials.worlds[i % 10] for i in range(n)], starts[torch.arange(n) % 10]


def fly(
    controller, reps: int, speed: float, distance: float, seed: int, throw: bool = True, *,
    env: str | None = None, world_seed: int = 0, randomize: bool = False,
) -> Flights:  # fmt: skip
    """``reps`` throws per grid azimuth at a hovering drone, or (``throw=False``) the same flights without.

    ``throw=False`` leaves the sphere parked: the same flight with nothing in sight, which tells a policy that
    dodges what it sees from one that keeps moving about whatever it sees (and is missed by luck).
    """
    grid, az, el, yaw = throws(reps, seed)
    n = len(az)
    cfg = SimConfig(yaw_mode="fixed", randomize=randomize)
    worlds, p0 = hover_worlds(env, world_seed, n)
    gen = torch.Generator().manual_seed(seed)
    state = reset(p0, cfg, yaw=yaw, generator=gen)
    scenes, slots = add_spheres(SceneBatch.from_scenes(worlds), 1, 0.3)
    a = az + yaw
    d = torch.stack([torch.cos(el) * torch.cos(a), torch.cos(el) * torch.sin(a), torch.sin(el)], -1)
    goal, max_speed, radius = p0.clone(), torch.full((n,), 2.0), torch.full((n,), 0.2)
    controller.reset(n)
    closest, sidestep = torch.full((n,), math.inf), torch.zeros(n, 2)
    speeds, offsets = [], []
    steps = int(math.ceil(2.0 * distance / speed / DT))  # like the benchmark's launcher: flies 2x the distance
    with torch.no_grad():
        for _ in range(15):  # settle with the sphere parked far away
            u, v_hat = controller.act(Situation(state, scenes, goal, max_speed, radius))
            state = step(state, u, v_hat, None, sample_dt(n, cfg, generator=gen), cfg, generator=gen)
        at_throw = state.p.clone()
        if throw:  # thrown from where the drone is now (it may have drifted while settling)
            centre, velocity = (state.p + distance * d)[:, None], (-speed * d)[:, None]
            scenes = set_spheres(scenes, slots, center=centre, velocity=velocity)
        for _ in range(steps):
            u, v_hat = controller.act(Situation(state, scenes, goal, max_speed, radius))
            dt = sample_dt(n, cfg, generator=gen)
            state = step(state, u, v_hat, None, dt, cfg, generator=gen)
            scenes = scenes.moved(dt)
            centre = scenes.sphere_center[torch.arange(n), slots[:, 0]]
            gap = (centre - state.p).norm(dim=-1)
            moved = state.p - at_throw
            moved = moved - (moved * d).sum(-1, keepdim=True) * d  # square to the throw
            step_out = torch.stack([moved[:, :2].norm(dim=-1), moved[:, 2]], -1)
            sidestep = torch.where((gap < closest)[:, None], step_out, sidestep)
            closest = torch.minimum(closest, gap)
            speeds.append(state.v.norm(dim=-1))
            offsets.append((state.p - p0).norm(dim=-1))
    return Flights(
        grid, closest < HIT, closest, el, sidestep,
        float(torch.stack(speeds).mean()), float(torch.stack(offsets).max()),
    )  # fmt: skip


def split(flights: Flights) -> dict[str, dict[str, float | None]]:
    """Hit rate of low and higher throws; median step out of the line for hits and misses (None: no throw)."""
    low = flights.elevation < LOW
    out: dict[str, dict[str, float | None]] = {}
    for name, m in (("low", low), ("high", ~low)):
        out[f"{name} throws"] = {"throws": int(m.sum()), "hit_rate": _mean(flights.hit[m].float())}
    for name, m in (("hits", flights.hit), ("misses", ~flights.hit)):
        step = flights.sidestep[m]
        out[name] = {"horizontal_m": _median(step[:, 0]), "vertical_m": _median(step[:, 1])}
    return out


def _mean(x: torch.Tensor) -> float | None:
    return round(float(x.mean()), 3) if len(x) else None


def _median(x: torch.Tensor) -> float | None:
    return round(float(x.median()), 3) if len(x) else None


def _fmt(x: float | None, spec: str = ".2f") -> str:
    return "-" if x is None else format(x, spec)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint", nargs="?", default=None, help="policy checkpoint directory")
    ap.add_argument("--method", default=None, help="no-avoid: the blind reference instead of a checkpoint")
    ap.add_argument("--reps", type=int, default=8, help="throws per azimuth")
    ap.add_argument("--speed", type=float, default=2.5, help="sphere speed, m/s")
    ap.add_argument("--distance", type=float, default=6.0, help="throw distance, m")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--env", choices=(*ENVS, "train"), default=None,
        help="hover in this benchmark env's worlds (or training worlds), not open ground",
    )  # fmt: skip
    ap.add_argument("--world-seed", type=int, default=0, help="the benchmark seed whose 10 hover worlds --env uses")
    ap.add_argument("--randomize", action="store_true", help="the benchmark's simulator randomisation")
    args = ap.parse_args()
    torch.set_num_threads(1)
    if args.method == "no-avoid":
        controller, label = GoalTracker(), "no-avoid"
    elif args.checkpoint:
        controller, label = PolicyController(load(args.checkpoint).eval(), RenderSettings()), args.checkpoint
    else:
        ap.error("give a checkpoint directory or --method no-avoid")
    where = {"env": args.env, "world_seed": args.world_seed, "randomize": args.randomize}
    flights = fly(controller, args.reps, args.speed, args.distance, args.seed, **where)
    idle = fly(controller, args.reps, args.speed, args.distance, args.seed, throw=False, **where)
    grid, rate, closest = flights.grid, flights.by_azimuth(flights.hit), flights.by_azimuth(flights.closest)
    ground = f"the hover points of {args.env} seed {args.world_seed}" if args.env else "open ground"
    print(
        f"{label}: one 0.3 m sphere at {args.speed} m/s from {args.distance} m, {args.reps} throws per azimuth, "
        f"over {ground}, randomisation {'on' if args.randomize else 'off'}"
    )
    for g, r, c in zip(grid.tolist(), rate.tolist(), closest.tolist(), strict=True):
        print(f"  azimuth {g:5.0f} deg (0 = ahead, 90 = left): hit rate {r:4.2f}   mean closest approach {c:.2f} m")
    parts = split(flights)
    throws_of = ("low throws", "high throws")
    rates = [f"{k}: {parts[k]['throws']}, hit {_fmt(parts[k]['hit_rate'], '.3f')}" for k in throws_of]
    print("  " + ", ".join(rates))
    for k in ("hits", "misses"):
        print(f"  {k}: step out of the line at closest approach {_fmt(parts[k]['horizontal_m'])} m horizontal, "
              f"{_fmt(parts[k]['vertical_m'], '+.2f')} m vertical (medians)")  # fmt: skip
    print(
        f"  with the throw: mean speed {flights.mean_speed:.2f} m/s, at most {flights.max_offset:.2f} m from "
        f"the hover point; nothing thrown: {idle.mean_speed:.2f} m/s, at most {idle.max_offset:.2f} m"
    )
    summary = {"checkpoint": label, **where, "speed": args.speed, "reps": args.reps,
               "hit_rate": round(float(rate.mean()), 3),
               "hit_rate_by_azimuth": dict(zip([int(g) for g in grid.tolist()], [round(x, 3) for x in rate.tolist()],
                                               strict=True)),
               **{k.replace(" ", "_"): v for k, v in parts.items()},
               "speed_with_throw": round(flights.mean_speed, 3), "speed_idle": round(idle.mean_speed, 3),
               "max_offset_with_throw": round(flights.max_offset, 3),
               "max_offset_idle": round(idle.max_offset, 3)}  # fmt: skip
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
