"""Suites: the paper's three tables, the depth-noise robustness study and the obstacle-size sweep.

Each suite is a list of :class:`~fly360.tasks.TaskSpec` (plus a depth-noise level); :func:`run_suite` runs
them for every method and writes one run directory per (method, setting) and the comparison tables.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from fly360.bench.methods import REFERENCES
from fly360.bench.protocol import Interrupted, Run, Setting, identity, load_results, run, save, with_duration
from fly360.errors import Fly360Error
from fly360.policies.checkpoint import FORMAT as POLICY_FORMAT
from fly360.runs.folders import write_text
from fly360.runs.provenance import provenance
from fly360.stopping import StopRequest
from fly360.tasks import TaskSpec

GAMMAS = (0.0, 0.05, 0.1, 0.2)
RADII = (0.01, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5)


@dataclass(frozen=True)
class Entry:
    spec: TaskSpec
    depth_noise: float = 0.0


def paper_suite() -> list[Entry]:
    """Every setting of the paper's hover, follow and film tables (16 settings)."""
    out = [Entry(TaskSpec("hover", env, objects=k, speed=s)) for env in ("park", "urban") for k in (3, 6)
           for s in (2.5, 5.0)]  # fmt: skip
    out += [Entry(TaskSpec("follow", env, speed=s)) for env in ("forest", "factory") for s in (1.5, 3.0)]
    out += [Entry(TaskSpec("film", env, speed=s)) for env in ("park", "forest") for s in (3.0, 6.0)]
    return out


def robustness_suite() -> list[Entry]:
    """The paper's three robustness settings (film forest, hover park, follow factory) at each gamma.

    The paper does not give their speeds / obstacle counts; we use film 3 m/s, hover K=6 at 2.5 m/s (the hover
    cell whose Fly360 CT matches the table's gamma = 0 row) and follow 1.5 m/s."""
    base = [TaskSpec("film", "forest", speed=3.0), TaskSpec("hover", "park", objects=6, speed=2.5),
            TaskSpec("follow", "factory", speed=1.5)]  # fmt: skip
    return [Entry(spec, g) for g in GAMMAS for spec in base]


def obstacle_size_suite() -> list[Entry]:
    """Hover CT versus obstacle radius at 5 m/s (park, K=6: the paper does not name scene or count)."""
    return [Entry(TaskSpec("hover", "park", objects=6, speed=5.0, radius=r)) for r in RADII]


SUITES: dict[str, Callable[[], list[Entry]]] = {
    "paper": paper_suite,
    "robustness": robustness_suite,
    "obstacle-size": obstacle_size_suite,
}


def find_checkpoints(root: str | Path | None) -> dict[str, str]:
    """``label -> directory`` for every sub-directory of ``root`` holding a policy checkpoint (``config.json``)."""
    if root is None:
        return {}
    root = Path(root)
    if not root.is_dir():
        raise Fly360Error(f"--checkpoints {root}: not a directory")
    found = {d.name: str(d) for d in sorted(root.iterdir()) if _is_policy(d)}
    if _is_policy(root):
        found[root.name] = str(root)
    return found


def _is_policy(directory: Path) -> bool:
    """A policy checkpoint, not another kind that shares the layout (e.g. ``weights/panodepth``)."""
    path = directory / "config.json"
    try:
        return path.is_file() and json.loads(path.read_text()).get("format") == POLICY_FORMAT
    except (OSError, json.JSONDecodeError, AttributeError):
        return False


def run_suite(name: str, out: str | Path, *, checkpoints: str | Path | None = None, methods: list[str] | None = None,
              trials: int = 10, seed: int = 0, duration: float | None = None, fast_policy: bool = True,
              log: Callable[[str], None] = print, depth: str | None = None, depth_checkpoint: str | None = None,
              depth_height: int | None = None, oracle_noise: str = "gaussian",
              tasks: list[str] | None = None, resume: bool = False, progress: bool = False,
              stop: StopRequest | None = None) -> dict:  # fmt: skip
    """Run suite ``name`` for the checkpoints under ``checkpoints`` and the references (or only ``methods``).

    Writes ``OUT/<method>/<setting>/`` run directories, ``OUT/suite.json`` (every summary) and
    ``OUT/tables.md`` (our figures beside the paper's). Depth-blind references run only at gamma 0.
    ``depth``: learned methods run the full RGB chain with that depth backend (references never see depth).
    ``tasks``: run only the suite's settings of these tasks (e.g. re-measure the follow rows).
    ``resume``: keep every setting whose run directory already holds a complete run of the same
    :func:`~fly360.bench.protocol.identity`. ``stop`` set (SIGINT, SIGTERM): the current setting keeps the steps
    it flew (marked incomplete), and ``suite.json`` and ``tables.md`` cover the settings done (``complete: false``).
    """
    if name not in SUITES:
        raise Fly360Error(f"unknown suite {name!r} (one of {', '.join(SUITES)})")
    entries = SUITES[name]()
    if tasks is not None:
        present = sorted({e.spec.task for e in entries})
        unknown = [t for t in tasks if t not in present]
        if unknown:
            raise Fly360Error(f"suite {name!r} has no {', '.join(unknown)} settings (its tasks: {', '.join(present)})")
        entries = [e for e in entries if e.spec.task in tasks]
    found = find_checkpoints(checkpoints)
    wanted = methods or [*found, *REFERENCES]
    for m in wanted:
        if m not in found and m not in REFERENCES:
            raise Fly360Error(f"method {m!r} has no checkpoint under {checkpoints} (found: {', '.join(found) or '-'})")
    out = Path(out)
    chain = {"depth": depth, "depth_checkpoint": depth_checkpoint, "depth_height": depth_height,
             "oracle_noise": oracle_noise}  # fmt: skip
    settings = [with_duration(Setting(e.spec, m, found.get(m), trials, seed, e.depth_noise, fast_policy,
                                      **({} if m in REFERENCES else chain)), duration)
                for m in wanted for e in entries if not (m in REFERENCES and e.depth_noise > 0)]  # fmt: skip
    rows, kept, start = [], 0, time.perf_counter()
    for setting in settings:
        run_dir = out / setting.method / setting.label()
        summary = _saved_summary(run_dir, setting) if resume else None
        if summary is None:
            if stop:
                break
            try:
                result: Run = run(setting, progress=progress, stop=stop)
            except Interrupted:  # stopped while the setting was being built: nothing of it to keep
                break
            save(result, run_dir)
            log(result.line())
            if not result.summary["complete"]:
                break
            summary, wall = result.summary, result.wall_s
        else:
            kept += 1
            wall = summary.pop("wall_s")
        rows.append({"method": setting.method, "label": setting.label(), "depth_noise": setting.depth_noise,
                     "spec": setting.spec.to_dict(), "summary": summary, "wall_s": round(wall, 3)})  # fmt: skip
    if kept:
        log(f"kept {kept} finished setting(s) of an earlier run in {out} (--resume)")
    doc = {"suite": name, "trials": trials, "seed": seed, "duration": duration, "methods": wanted, "tasks": tasks,
           "runs": rows, "complete": len(rows) == len(settings),
           "depth": depth, "depth_checkpoint": depth_checkpoint,
           "wall_s": round(time.perf_counter() - start, 3), "provenance": provenance()}  # fmt: skip
    from fly360.bench.tables import write_tables

    write_text(out / "suite.json", json.dumps(doc, indent=1))
    write_tables(doc, out / "tables.md")
    return doc


def _saved_summary(run_dir: Path, setting: Setting) -> dict | None:
    """The summary (with ``wall_s``) of a complete saved run of ``setting`` in ``run_dir``, else ``None``."""
    try:
        doc = load_results(run_dir)
    except Fly360Error:
        return None
    if doc.get("identity") != identity(setting) or not doc["summary"].get("complete", False):
        return None
    return {**doc["summary"], "wall_s": doc.get("wall_s", 0.0)}
