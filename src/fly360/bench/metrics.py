"""The benchmark's metrics from recorded episodes (time-major arrays ``(T, B, ...)``).

SR and CT follow the paper exactly: ``SR = (1/N) sum_i 1[no collision in trial i]`` and
``CT = (1/N) sum_i c_i T_i^coll`` with ``T_i^coll`` the total time in collision of trial i and ``c_i`` its
collision indicator (so CT is the mean over *all* trials, the collision-free ones counting 0).
"""

from __future__ import annotations

import math

import numpy as np

Z95 = 1.959964  # two-sided 95% normal quantile


def contact_onsets(hit: np.ndarray) -> np.ndarray:
    """``hit`` ``(T, ...)`` bool -> the same shape, true at the first step of each run of in-collision steps
    (one per separate contact)."""
    hit = np.asarray(hit, bool)
    return hit & ~np.concatenate([np.zeros((1, *hit.shape[1:]), bool), hit[:-1]])


def episode_metrics(hit: np.ndarray, dt: np.ndarray, p: np.ndarray, goal: np.ndarray, v: np.ndarray,
                    a: np.ndarray, clearance: np.ndarray, drone_radius: float) -> list[dict]:  # fmt: skip
    """Per-trial metrics.

    ``hit`` ``(T, B)`` bool (in collision during step t), ``dt`` ``(T, B)`` step durations, ``p``/``goal``/
    ``v``/``a`` ``(T, B, 3)``, ``clearance`` ``(T, B)`` drone centre to nearest surface. Returns one dict per
    trial: ``collided``, ``collision_time`` (s), ``collisions`` (separate contacts), ``tracking_error``
    (mean distance to the goal, m), ``min_clearance`` (smallest gap between the drone's sphere and any
    obstacle, m; 0 on contact), ``mean_speed`` (m/s), ``jerk_rms`` (m/s^3), ``duration`` (s).
    """
    hit = np.asarray(hit, bool)
    dt = np.asarray(dt, np.float64)
    jerk = np.diff(np.asarray(a, np.float64), axis=0) / dt[1:, :, None] if len(dt) > 1 else np.zeros((1, *a.shape[1:]))
    per = {
        "collided": hit.any(0),
        "collision_time": (dt * hit).sum(0),
        "collisions": contact_onsets(hit).sum(0),
        "tracking_error": np.linalg.norm(np.asarray(p) - np.asarray(goal), axis=-1).mean(0),
        "min_clearance": np.maximum(np.asarray(clearance).min(0) - drone_radius, 0.0),
        "mean_speed": np.linalg.norm(np.asarray(v), axis=-1).mean(0),
        "jerk_rms": np.sqrt((jerk**2).sum(-1).mean(0)),
        "duration": dt.sum(0),
    }
    out = []
    for i in range(hit.shape[1]):
        row = {}
        for key, values in per.items():
            x = values[i]
            row[key] = bool(x) if key == "collided" else int(x) if key == "collisions" else round(float(x), 6)
        out.append(row)
    return out


def success_interval(successes: int, trials: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval (95% by default) of a success rate measured on ``trials`` independent trials.

    Why it is reported: 80 trials pin an SR near one half down only to about +-11 points, and closed-loop
    trials are chaotic, so a numerically different run of one policy on the same worlds (bf16 against fp32
    convolutions) moved a set of 80 by 12 trials (docs/experiments.md, "bf16 against fp32 convolutions in the
    benchmark"). Wilson's interval, unlike the normal one, stays inside [0, 1] and does not collapse to a point at
    0/n or n/n.
    """
    if trials < 1 or not 0 <= successes <= trials:
        raise ValueError(f"success_interval needs 0 <= successes <= trials and trials >= 1, got {successes}/{trials}")
    p, n, z2 = successes / trials, trials, z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    # at 0/n (n/n) the outer bound is 0 (1) exactly; the closed form leaves a rounding residue there
    return (0.0 if successes == 0 else centre - half), (1.0 if successes == trials else centre + half)


def summarize(episodes: list[dict]) -> dict:
    """SR, CT (paper definitions), SR's 95% interval (``sr_low``, ``sr_high``), the means of the other
    per-trial metrics and, where the episodes count them, the thrown obstacles and the share that hit the drone
    (``hit_share``: it still separates methods where every SR is 0)."""
    n = len(episodes)
    if n == 0:
        raise ValueError("summarize needs at least one episode")
    successes = sum(not e["collided"] for e in episodes)
    low, high = success_interval(successes, n)
    out = {
        "sr": successes / n,
        "sr_low": low,
        "sr_high": high,
        "successes": successes,
        "trials": n,
        "ct": sum(e["collided"] * e["collision_time"] for e in episodes) / n,
    }
    for key in ("collisions", "tracking_error", "min_clearance", "mean_speed", "jerk_rms"):
        out[key] = float(np.mean([e[key] for e in episodes]))
    out["min_clearance_worst"] = float(min(e["min_clearance"] for e in episodes))
    if all("throws" in e for e in episodes):  # thrown obstacles: how many touched the drone
        out["throws"] = sum(e["throws"] for e in episodes)
        out["throws_hit"] = sum(e["throws_hit"] for e in episodes)
        out["hit_share"] = out["throws_hit"] / out["throws"] if out["throws"] else None
    return {k: round(v, 6) if isinstance(v, float) else v for k, v in out.items()}
