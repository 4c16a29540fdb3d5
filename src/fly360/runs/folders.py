"""Outputs every command writes: the policy (check before the work, create missing parents, refuse to replace
unless ``--force``, write atomically), folders, and the "table for a person, JSON for a program" report pair."""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from contextlib import contextmanager, suppress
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
    write_text(out / f"{stem}.md", markdown)
    return write_text(out / f"{stem}.json", json.dumps(doc, indent=1))


def _first_existing(path: Path) -> Path:
    """The nearest ancestor of ``path`` (or ``path`` itself) that exists."""
    for candidate in (path, *path.parents):
        if candidate.exists():
            return candidate
    return Path(".")


def check_output(path: str | Path, *, force: bool = False, folder: bool = False, flag: str = "--out") -> Path:
    """Check an output path before the work starts, without creating anything.

    Missing parent folders are fine (the writer creates them); a parent that is a file, a folder that cannot be
    written, a file where a folder is wanted (or the reverse) and an existing output are errors naming ``flag``
    (the last unless ``force``). Returns ``path`` as a :class:`Path`."""
    path = Path(path)
    kind = "folder" if folder else "file"
    if path.exists():
        if folder != path.is_dir():
            raise Fly360Error(f"{flag} {path}: is a {'file' if folder else 'folder'}, expected an output {kind}")
        if not force and (not folder or any(path.iterdir())):
            raise Fly360Error(f"{flag} {path}: already exists; pass --force to replace it")
    base = _first_existing(path.parent)
    if not base.is_dir():
        raise Fly360Error(f"{flag} {path}: {base} is a file, not a folder")
    if not os.access(base, os.W_OK | os.X_OK):
        raise Fly360Error(f"{flag} {path}: cannot write in {base}")
    return path


@contextmanager
def atomic_file(path: str | Path) -> Iterator[Path]:
    """Yield a temporary name beside ``path`` (same suffix, parent folders created) to write the file to; it
    replaces ``path`` when the block ends without an error and is removed after one, with the folders made
    for it, so a reader never sees a half-written output and a failed command leaves nothing behind."""
    path = Path(path)
    made = [p for p in (path.parent, *path.parent.parents) if not p.exists()]
    output_dir(path.parent)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        for folder in made:  # deepest first: the folders made for this file go with it
            with suppress(OSError):
                folder.rmdir()
        raise


def write_text(path: str | Path, text: str) -> Path:
    """``path`` written atomically (:func:`atomic_file`)."""
    with atomic_file(path) as tmp:
        tmp.write_text(text)
    return Path(path)
