"""Output folders and the "table for a person, JSON for a program" report pair every command writes."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from fly360.errors import Fly360Error


def output_dir(path: str | Path) -> Path:
    """``path`` created if missing; a folder that cannot be made is a clear error, not an ``OSError``."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise Fly360Error(f"cannot create output folder {path} ({exc})") from None
    return path


def write_report(out: str | Path, stem: str, markdown: str, doc: dict[str, Any]) -> Path:
    """``OUT/STEM.md`` and ``OUT/STEM.json``; returns the JSON path."""
    out = output_dir(out)
    (out / f"{stem}.md").write_text(markdown)
    path = out / f"{stem}.json"
    path.write_text(json.dumps(doc, indent=1))
    return path
