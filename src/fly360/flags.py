"""The command line's shared vocabulary: one parser class, the flags several sub-commands take, old names.

Every sub-command names one idea with one flag (README, "Flags"): ``--env`` a procedural world and
``--scene`` a scene file, ``--depth`` a depth backend, ``--depth-checkpoint`` its weights, ``--depth-height``
the panorama height it runs at, ``--init-from`` starting weights, ``--speed`` / ``--radius`` thrown obstacles,
``--force`` replacing an existing output. Names that meant the same before are kept as hidden aliases
(:func:`alias`) that still work and say what the flag is called now.
"""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any, NoReturn


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line on stderr (exit 2) pointing at ``--help``."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class _Renamed(argparse.Action):
    """A hidden old flag name: stores into the new flag's destination and notes the new name once."""

    def __init__(self, option_strings: list[str], dest: str, *, new: str, **kwargs: Any) -> None:
        self.new = new
        super().__init__(option_strings, dest, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None) -> None:  # noqa: ANN001 (argparse's API)
        print(f"{parser.prog}: note: {option_string} is now {self.new}", file=sys.stderr)
        setattr(namespace, self.dest, True if self.nargs == 0 else values)


def alias(parser: argparse.ArgumentParser, old: str, new: argparse.Action) -> None:
    """Accept ``old`` as a hidden synonym of the flag ``new`` (the action ``add_argument`` returned)."""
    parser.add_argument(
        old, dest=new.dest, new=new.option_strings[0], action=_Renamed, nargs=new.nargs,
        type=new.type, choices=new.choices, metavar=new.metavar, default=argparse.SUPPRESS, help=argparse.SUPPRESS,
    )  # fmt: skip


def add_force(parser: argparse.ArgumentParser, what: str = "output") -> argparse.Action:
    """``--force``: replace an existing ``what`` instead of refusing."""
    return parser.add_argument("--force", action="store_true", help=f"replace an existing {what}")


def _whole(text: str, minimum: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < minimum:
        raise argparse.ArgumentTypeError(f"expected a number >= {minimum}, got {value}")
    return value


def positive_int(text: str) -> int:
    """An argparse type: an integer >= 1."""
    return _whole(text, 1)


def non_negative_int(text: str) -> int:
    """An argparse type: an integer >= 0."""
    return _whole(text, 0)


def finite_float(text: str) -> float:
    """An argparse type: a finite number."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def non_negative_float(text: str) -> float:
    """An argparse type: a finite number >= 0."""
    value = finite_float(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return value


def positive_float(text: str) -> float:
    """An argparse type: a finite number > 0."""
    value = finite_float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return value
