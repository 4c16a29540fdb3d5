"""Merge benchmark suite runs made one method at a time and publish them under docs/results/.

    python scripts/publish_results.py paper results/paper results/paper-weights --out docs/results/paper

Each input folder is the ``--out`` of one ``fly360 bench --suite NAME`` call (its ``suite.json`` and the run
directories ``<method>/<setting>/``) or a folder this script published (``<method>/<setting>.json``), so one
method's new runs can replace its rows in the published tables:
``python scripts/publish_results.py paper docs/results/paper results/paper-fly360 --out docs/results/paper``.
Writes ``OUT/tables.md`` (every method beside the paper's figures, via
``fly360.bench.tables``), ``OUT/suite.json`` (the merged summaries) and ``OUT/<method>/<setting>.json`` (each
run's ``results.json``: setting, seeds, summary, every episode's metrics). Later inputs win for a method
that appears twice. Rows of settings the suite no longer has (a task whose definition changed, e.g. the
follow task's default obstacles) are dropped, and their files removed from OUT, so the tables show only the
current suite.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from fly360.bench.protocol import Setting
from fly360.bench.suites import SUITES
from fly360.bench.tables import write_tables
from fly360.runs.folders import output_dir


def current_labels(suite: str) -> set[str]:
    """The run labels of the suite as it is defined now."""
    return {Setting(e.spec, depth_noise=e.depth_noise).label() for e in SUITES[suite]()}


def merge(suite: str, sources: list[Path]) -> tuple[dict, dict[tuple[str, str], Path]]:
    rows: dict[tuple[str, str], dict] = {}
    runs: dict[tuple[str, str], Path] = {}
    meta: dict = {}
    for src in sources:
        doc = json.loads((src / "suite.json").read_text())
        if doc["suite"] != suite:
            raise SystemExit(f"{src}: a {doc['suite']!r} suite, not {suite!r}")
        meta = {k: doc[k] for k in ("trials", "seed", "duration")}
        for row in doc["runs"]:
            key = (row["method"], row["label"])
            rows[key] = row
            run = src / row["method"] / row["label"] / "results.json"
            if not run.is_file():  # a folder this script published: <method>/<label>.json
                run = src / row["method"] / f"{row['label']}.json"
            if not run.is_file():
                raise SystemExit(f"{src}: no results for {row['method']} {row['label']} ({run.name} missing)")
            runs[key] = run
    labels = current_labels(suite)
    for key in [k for k in rows if k[1] not in labels]:
        print(f"dropped {key[0]} {key[1]}: not a setting of the {suite!r} suite any more")
        del rows[key], runs[key]
    methods = list(dict.fromkeys(method for method, _ in rows))
    merged = {"suite": suite, **meta, "methods": methods, "runs": list(rows.values()), "depth": None,
              "depth_checkpoint": None, "wall_s": sum(r["wall_s"] for r in rows.values())}  # fmt: skip
    return merged, runs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("suite", help="paper, robustness or obstacle-size")
    ap.add_argument("sources", nargs="+", type=Path, help="folders written by fly360 bench --suite")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    doc, runs = merge(args.suite, args.sources)
    output_dir(args.out)
    (args.out / "suite.json").write_text(json.dumps(doc, indent=1) + "\n")
    write_tables(doc, args.out / "tables.md")
    for (method, label), path in runs.items():
        target = output_dir(args.out / method) / f"{label}.json"
        if path.resolve() != target.resolve():  # publishing over a source folder keeps its files
            shutil.copyfile(path, target)
    for stale in args.out.glob("*/*.json"):
        if (stale.parent.name, stale.stem) not in runs:
            stale.unlink()
    print(f"{len(runs)} runs of {', '.join(doc['methods'])} -> {args.out}/tables.md")


if __name__ == "__main__":
    main()
