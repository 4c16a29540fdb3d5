"""The fly log: one JSON object per line, written as the loop runs, drawn by ``fly360 replay FLYLOG``.

Record types (``"type"``): ``header`` (configuration, first line), ``cycle`` (every control cycle: input ages,
vehicle state, goal, depth summary, policy output, command sent, status and safety flags, per-stage latency in
ms), ``event`` (warnings and state changes, with ``message``), ``summary`` (last line). World vectors are ENU
metres in the autopilot's local frame; the sent setpoint is also logged as the FRD numbers in the message.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import IO, Any

import numpy as np

from fly360.errors import Fly360Error


def _plain(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float):
        return round(x, 6) if math.isfinite(x) else None
    return x


class FlyLog:
    """Append records to a JSON-lines file (flushed per line, so a crash keeps everything before it)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f: IO[str] = self.path.open("w")

    def write(self, kind: str, **fields: Any) -> None:
        self._f.write(json.dumps({"type": kind, **_plain(fields)}, allow_nan=False) + "\n")
        self._f.flush()

    def close(self) -> None:
        self._f.close()


def read_fly_log(path: str | Path) -> list[dict]:
    """Every record of a fly log (a truncated last line, from a crash, is skipped)."""
    path = Path(path)
    if not path.is_file():
        raise Fly360Error(f"fly log {path} not found")
    records = []
    lines = path.read_text().splitlines()
    for i, line in enumerate(lines):
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            if i == len(lines) - 1:
                break
            raise Fly360Error(f"{path}:{i + 1}: not a JSON line (is this a fly log from fly360 fly?)") from None
        if not isinstance(rec, dict) or "type" not in rec:
            raise Fly360Error(f"{path}:{i + 1}: not a fly-log record (no 'type')")
        records.append(rec)
    if not records or records[0]["type"] != "header":
        raise Fly360Error(f"{path}: not a fly log (the first line must be a header record)")
    return records


def is_fly_log(path: str | Path) -> bool:
    p = Path(path)
    if not p.is_file():
        return False
    with p.open() as f:
        first = f.readline()
    try:
        return json.loads(first).get("type") == "header"
    except (json.JSONDecodeError, AttributeError):
        return False


STATUS_COLOURS = {"fly": None, "hold": "orange", "gated": "lightgrey"}


def plot_fly_log(path: str | Path, out: str | Path) -> Path:
    """Timeline (speeds, nearest depth, latency per stage, status bands) beside the flown trajectory."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    records = read_fly_log(path)
    cycles = [r for r in records if r["type"] == "cycle" and r["state"]["p"] is not None]
    if not cycles:
        raise Fly360Error(f"{path}: the log has no control cycles with vehicle telemetry (the vehicle was never heard)")
    t = np.array([c["t"] for c in cycles])
    status = [c["status"] for c in cycles]

    def series(key: str, sub: str | None = None) -> np.ndarray:
        out = []
        for c in cycles:
            v = c.get(key)
            v = v.get(sub) if isinstance(v, dict) and sub else v
            out.append(np.nan if v is None else v)
        return np.array(out, dtype=np.float64)

    p = np.array([c["state"]["p"] for c in cycles], np.float64)
    v = np.array([c["state"]["v"] for c in cycles], np.float64)
    cmd = np.array([c["command"]["v_world"] if c.get("command") else [np.nan] * 3 for c in cycles], np.float64)
    goal = np.array([c["goal"] if c.get("goal") else [np.nan] * 3 for c in cycles], np.float64)

    fig = plt.figure(figsize=(13, 7.5))
    grid = fig.add_gridspec(3, 2, width_ratios=[1.6, 1])
    ax_v, ax_d, ax_l = (fig.add_subplot(grid[i, 0]) for i in range(3))
    ax_m = fig.add_subplot(grid[:, 1])
    for ax in (ax_v, ax_d, ax_l):
        _status_bands(ax, t, status)
    ax_v.plot(t, np.linalg.norm(v, axis=1), color="black", lw=1.0, label="measured speed")
    ax_v.plot(t, np.linalg.norm(cmd, axis=1), color="tab:blue", lw=1.0, label="commanded speed")
    ax_v.set_ylabel("m/s")
    ax_v.legend(fontsize=7, loc="upper right")
    ax_d.plot(t, series("depth", "min"), color="tab:red", lw=1.0, label="nearest depth")
    ax_d.plot(t, series("depth", "median"), color="tab:green", lw=1.0, label="median depth")
    ax_d.set_ylabel("m")
    ax_d.legend(fontsize=7, loc="upper right")
    bottom = np.zeros(len(t))
    for stage, colour in (("perception", "tab:purple"), ("decision", "tab:orange"), ("control", "tab:cyan")):
        ms = np.nan_to_num(series("latency_ms", stage))
        ax_l.fill_between(t, bottom, bottom + ms, step="mid", color=colour, alpha=0.7, label=stage)
        bottom = bottom + ms
    ax_l.set_ylabel("latency (ms)")
    ax_l.set_xlabel("time (s)")
    ax_l.legend(fontsize=7, loc="upper right")
    ax_m.plot(p[:, 0], p[:, 1], "-", color="black", lw=1.0, label="flown")
    ax_m.plot(goal[:, 0], goal[:, 1], "--", color="royalblue", lw=1.0)
    ax_m.plot(goal[-1:, 0], goal[-1:, 1], "P", color="royalblue", ms=9, label="goal (last)")
    held = np.array([s == "hold" for s in status])
    ax_m.plot(p[held, 0], p[held, 1], ".", color="orange", ms=4, label="hold (failsafe)")
    ax_m.plot(p[:1, 0], p[:1, 1], "o", color="green", ms=6, label="start")
    ax_m.set_aspect("equal", adjustable="datalim")
    ax_m.set_xlabel("x east (m)")
    ax_m.set_ylabel("y north (m)")
    ax_m.legend(fontsize=7)
    head = records[0]
    fig.suptitle(f"fly log {Path(path).name}: {head.get('policy', '?')} + {head.get('backend', '?')} depth, "
                 f"{head.get('rate', '?')} Hz, {len(cycles)} cycles "
                 f"({sum(s == 'hold' for s in status)} hold, {sum(s == 'gated' for s in status)} gated)",
                 fontsize=10)  # fmt: skip
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def _status_bands(ax, t: np.ndarray, status: list[str]) -> None:
    """Shade the cycles where the loop held (orange) or was gated (grey)."""
    if len(t) < 2:
        return
    half = np.diff(t, prepend=t[0] - (t[1] - t[0]))
    for i, s in enumerate(status):
        colour = STATUS_COLOURS.get(s)
        if colour:
            ax.axvspan(t[i] - half[i], t[i], color=colour, alpha=0.3, lw=0)
