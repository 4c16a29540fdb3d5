"""Markdown tables in the paper's layout, our figure beside the paper's in every cell: ``ours (paper)``.

The paper's figures ship with the package (``paper/*.csv``, transcribed from the paper's tables). A cell
reads ``SR 3/10 (6/10)`` / ``CT 0.41 (0.13)``; ``-`` where one side has no figure.
"""

from __future__ import annotations

import csv
from pathlib import Path

from fly360.runs.folders import write_text

PAPER_DIR = Path(__file__).parent / "paper"
PAPER_NAME = {"vit-lstm": "vit", "vit-fc": "vit"}  # our registry names -> the paper's row names
REFERENCE_VIEW = {"no-avoid": "reference", "oracle": "reference (privileged)", "circling": "reference (blind motion)"}


def read_paper(name: str) -> list[dict]:
    """Rows of ``paper/<name>.csv`` (comment lines skipped)."""
    with open(PAPER_DIR / f"{name}.csv") as f:
        return list(csv.DictReader(line for line in f if not line.startswith("#")))


def _sr(successes: object, trials: object) -> str:
    return f"{int(successes)}/{int(trials)}"


def _cell(ours: dict | None, paper: dict | None) -> tuple[str, str]:
    """(SR cell, CT cell) as ``ours (paper)``."""
    o_sr = _sr(ours["successes"], ours["trials"]) if ours else "-"
    o_ct = f"{ours['ct']:.2f}" if ours else "-"
    if paper is None:
        return o_sr, o_ct
    return f"{o_sr} ({_sr(paper['sr_success'], paper['sr_trials'])})", f"{o_ct} ({float(paper['ct_s']):.2f})"


def _ours(doc: dict, task: str, depth_noise: float = 0.0) -> dict[tuple, dict]:
    """``(method, env, objects, speed, radius) -> summary`` of a suite document's runs of ``task``."""
    out = {}
    for r in doc["runs"]:
        s = r["spec"]
        if s["task"] == task and abs(r["depth_noise"] - depth_noise) < 1e-9:
            out[(r["method"], s["env"], s["objects"], float(s["speed"]), float(s["radius"]))] = r["summary"]
    return out


def task_table(doc: dict, task: str) -> str:
    """The paper's hover / follow / film table with our methods' cells beside the paper's."""
    paper = read_paper({"hover": "hover", "follow": "follow", "film": "film"}[task])
    ours = _ours(doc, task)
    speed_key = "target_speed_mps" if task == "follow" else "obstacle_speed_mps"
    if task == "hover":
        columns = [(3, 2.5), (3, 5.0), (6, 2.5), (6, 5.0)]
        heads = [f"K={k}, {s:g} m/s" for k, s in columns]
    else:
        speeds = sorted({float(r[speed_key]) for r in paper})
        columns = [(None, s) for s in speeds]
        heads = [f"{'target' if task == 'follow' else 'obstacles'} {s:g} m/s" for s in speeds]
    scenes = list(dict.fromkeys(r["scene"] for r in paper))
    lines = ["| Scene | View | Method | " + " | ".join(f"{h} SR | {h} CT (s)" for h in heads) + " |"]
    lines.append("|" + "---|" * (3 + 2 * len(columns)))
    our_methods = list(dict.fromkeys(m for (m, *_rest) in ours))
    for scene in scenes:
        rows = [r for r in paper if r["scene"] == scene]
        paper_methods = list(dict.fromkeys(r["method"] for r in rows))
        view = {r["method"]: r["view"] for r in rows}
        mapped = {PAPER_NAME.get(m, m): m for m in our_methods}
        for pm in paper_methods + [m for m in our_methods if PAPER_NAME.get(m, m) not in paper_methods]:
            mine = mapped.get(pm) if pm in paper_methods else pm
            cells = []
            for k, s in columns:
                pr = next((r for r in rows if r["method"] == pm and float(r[speed_key]) == s
                           and (k is None or int(r["objects"]) == k)), None)  # fmt: skip
                key_k = (
                    k
                    if k is not None
                    else next((kk for (m, e, kk, sp, rad) in ours if m == mine and e == scene and sp == s), None)
                )
                o = ours.get((mine, scene, key_k, s, 0.3)) if mine else None
                cells.extend(_cell(o, pr))
            name = pm if mine in (None, pm) else f"{pm} (ours: {mine})"
            lines.append(
                f"| {scene} | {view.get(pm, REFERENCE_VIEW.get(pm, 'ours'))} | {name} | " + " | ".join(cells) + " |"
            )
    return "\n".join(lines)


def claim_table(doc: dict) -> str:
    """Per method, the mean over each task's settings of SR (collision-free trials of 10) and CT: the paper's
    claim in one table; the paper's own mean in brackets where it has the method."""
    tasks = ("hover", "follow", "film")

    def means(rows: list[tuple[float, float]]) -> tuple[float, float] | None:
        return (sum(r[0] for r in rows) / len(rows), sum(r[1] for r in rows) / len(rows)) if rows else None

    paper = {t: read_paper(t) for t in tasks}
    methods = list(dict.fromkeys(r["method"] for r in doc["runs"]))
    lines = ["| method | " + " | ".join(f"{t} SR | {t} CT (s)" for t in tasks) + " |", "|" + "---|" * 7]
    for m in methods:
        cells = []
        for t in tasks:
            ours = means([(10.0 * r["summary"]["successes"] / r["summary"]["trials"], r["summary"]["ct"])
                          for r in doc["runs"] if r["method"] == m and r["spec"]["task"] == t
                          and abs(r["depth_noise"]) < 1e-9])  # fmt: skip
            theirs = means([(10.0 * float(r["sr_success"]) / float(r["sr_trials"]), float(r["ct_s"]))
                            for r in paper[t] if r["method"] == PAPER_NAME.get(m, m)])  # fmt: skip
            o_sr, o_ct = (f"{ours[0]:.1f}", f"{ours[1]:.2f}") if ours else ("-", "-")
            if theirs:
                o_sr, o_ct = f"{o_sr} ({theirs[0]:.1f})", f"{o_ct} ({theirs[1]:.2f})"
            cells += [o_sr, o_ct]
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def robustness_table(doc: dict) -> str:
    paper = read_paper("robustness")
    settings = [("film", "forest", "Filming (Forest)"), ("hover", "park", "Hovering (Park)"),
                ("follow", "factory", "Following (Factory)")]  # fmt: skip
    methods = list(dict.fromkeys(r["method"] for r in doc["runs"]))
    gammas = sorted({float(r["gamma"]) for r in paper} | {float(r["depth_noise"]) for r in doc["runs"]})
    lines = ["| Method | gamma | " + " | ".join(f"{t} SR | {t} CT (s)" for *_x, t in settings) + " |",
             "|" + "---|" * (2 + 2 * len(settings))]  # fmt: skip
    for m in methods:
        for g in gammas:
            cells = []
            for task, env, _title in settings:
                o = next((r["summary"] for r in doc["runs"] if r["method"] == m and r["spec"]["task"] == task
                          and r["spec"]["env"] == env and abs(r["depth_noise"] - g) < 1e-9), None)  # fmt: skip
                pr = next((r for r in paper if r["task"] == task and abs(float(r["gamma"]) - g) < 1e-9), None)
                cells.extend(_cell(o, pr if PAPER_NAME.get(m, m).startswith("fly360") else None))
            if any(c != "-" for c in cells[::2]):  # depth-blind references only run at gamma 0
                lines.append(f"| {m} | {g:g} | " + " | ".join(cells) + " |")
    for g in gammas:  # the paper's own rows (Fly360), for methods that have no paper figure
        cells = []
        for task, _env, _title in settings:
            pr = next((r for r in paper if r["task"] == task and abs(float(r["gamma"]) - g) < 1e-9), None)
            cells += [_sr(pr["sr_success"], pr["sr_trials"]), f"{float(pr['ct_s']):.2f}"] if pr else ["-", "-"]
        lines.append(f"| paper: Fly360 | {g:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def obstacle_size_table(doc: dict) -> str:
    paper = {float(r["radius_m"]): float(r["ct_s"]) for r in read_paper("obstacle-size")}
    methods = list(dict.fromkeys(r["method"] for r in doc["runs"]))
    radii = sorted(set(paper) | {float(r["spec"]["radius"]) for r in doc["runs"]})
    lines = ["| radius (m) | " + " | ".join(f"{m} SR | {m} CT (s)" for m in methods) + " | paper: Fly360 CT (s) |",
             "|" + "---|" * (2 + 2 * len(methods))]  # fmt: skip
    for rad in radii:
        cells = []
        for m in methods:
            o = next((r["summary"] for r in doc["runs"] if r["method"] == m
                      and abs(float(r["spec"]["radius"]) - rad) < 1e-9), None)  # fmt: skip
            p_ct = paper.get(rad) if PAPER_NAME.get(m, m).startswith("fly360") else None
            sr = _sr(o["successes"], o["trials"]) if o else "-"
            ct = f"{o['ct']:.2f}" if o else "-"
            cells += [sr, ct if p_ct is None else f"{ct} ({p_ct:.2f})"]
        paper_ct = f"{paper[rad]:.2f}" if rad in paper else "-"
        lines.append(f"| {rad:g} | " + " | ".join(cells) + f" | {paper_ct} |")
    return "\n".join(lines)


def hit_share_table(doc: dict, task: str) -> str:
    """Thrown obstacles that hit the drone, of those thrown, per method and setting of ``task`` (depth noise 0):
    it still ranks methods where every SR is 0. Empty when the runs do not count throws."""
    runs = [r for r in doc["runs"] if r["spec"]["task"] == task and r["depth_noise"] == 0
            and r["summary"].get("throws")]  # fmt: skip
    if not runs:
        return ""
    labels = list(dict.fromkeys(r["label"] for r in runs))
    methods = list(dict.fromkeys(r["method"] for r in runs))
    by = {(r["method"], r["label"]): r["summary"] for r in runs}
    lines = ["| Method | " + " | ".join(labels) + " | all |", "|" + "---|" * (len(labels) + 2)]
    for m in methods:
        cells, hit, thrown = [], 0, 0
        for label in labels:
            s = by.get((m, label))
            if s is None:
                cells.append("-")
                continue
            hit, thrown = hit + s["throws_hit"], thrown + s["throws"]
            cells.append(f"{100 * s['hit_share']:.1f}% ({s['throws_hit']}/{s['throws']})")
        lines.append(f"| {m} | " + " | ".join(cells) + f" | {100 * hit / max(thrown, 1):.1f}% |")
    return "\n".join(lines)


def write_tables(doc: dict, path: str | Path) -> Path:
    """``tables.md`` for a suite document (see :func:`fly360.bench.suites.run_suite`)."""
    head = [
        f"# Benchmark suite `{doc['suite']}`",
        "",
        f"{doc['trials']} trials per setting, seed {doc['seed']}"
        + (f", episodes of {doc['duration']:g} s (shortened)" if doc.get("duration") else ", 2-minute episodes")
        + f"; wall time {doc['wall_s']:.0f} s. Cells: **ours (paper)**; SR = collision-free trials, "
        "CT = mean total collision time over all trials (s).",
        "",
    ]
    if not doc.get("complete", True):
        done = len(doc["runs"])
        head += [f"Incomplete: {done} settings done; `fly360 bench --suite ... --resume` runs the rest.", ""]
    if doc["suite"] == "paper":
        body = []
        for task, title in (("hover", "Hovering maintenance"), ("follow", "Dynamic target following"),
                            ("film", "Fixed-trajectory filming")):  # fmt: skip
            body += [f"## {title}", "", task_table(doc, task), ""]
            hits = hit_share_table(doc, task)
            if hits:
                body += ["Thrown obstacles that hit the drone, of those thrown (ours only):", "", hits, ""]
        body += ["## Task means (the paper's claim)", "", "Mean over each task's settings: SR out of 10, CT in s.",
                 "", claim_table(doc), ""]  # fmt: skip
    elif doc["suite"] == "robustness":
        body = ["## Depth-noise robustness (paper figures are Fly360's)", "", robustness_table(doc), ""]
    else:
        body = ["## Hover CT versus obstacle radius, 5 m/s (paper figures are Fly360's)", "",
                obstacle_size_table(doc), ""]  # fmt: skip
    return write_text(path, "\n".join(head + body))
