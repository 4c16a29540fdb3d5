"""The benchmark's metrics from recorded episodes (time-major arrays ``(T, B, ...)``).

SR and CT follow the paper exactly: ``SR = (1/N) sum_i 1[no collision in trial i]`` and
``CT = (1/N) sum_i c_i T_i^coll`` with ``T_i^coll`` the total time in collision of trial i and ``c_i`` its
collision indicator (so CT is the mean over *all* trials, the collision-free ones counting 0).
"""

from __future__ import annotations

import numpy as np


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


def summarize(episodes: list[dict]) -> dict:
    """SR, CT (paper definitions) and the means of the other per-trial metrics."""
    n = len(episodes)
    if n == 0:
        raise ValueError("summarize needs at least one episode")
    successes = sum(not e["collided"] for e in episodes)
    out = {
        "sr": successes / n,
        "successes": successes,
        "trials": n,
        "ct": sum(e["collided"] * e["collision_time"] for e in episodes) / n,
    }
    for key in ("collisions", "tracking_error", "min_clearance", "mean_speed", "jerk_rms"):
        out[key] = float(np.mean([e[key] for e in episodes]))
    out["min_clearance_worst"] = float(min(e["min_clearance"] for e in episodes))
    return {k: round(v, 6) if isinstance(v, float) else v for k, v in out.items()}
