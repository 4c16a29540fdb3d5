"""User-facing errors: raised for bad input (files, sizes, values) and printed by the CLI without a traceback."""

import math
import numbers
from typing import Any


class Fly360Error(ValueError):
    """Bad input named clearly: what is wrong and where (file, entry, field)."""


def require_number(value: Any, what: str, *, positive: bool = False, integer: bool = False) -> None:
    """Raise :class:`Fly360Error` naming ``what`` unless ``value`` is a finite number >= 0 (> 0 if ``positive``;
    an ``int`` if ``integer``). Booleans are not numbers here, though Python counts them as ints."""
    kinds = numbers.Integral if integer else numbers.Real  # numpy scalars included
    ok = isinstance(value, kinds) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or value < 0 or (positive and value == 0):
        sign = "a positive" if positive else "a non-negative"
        raise Fly360Error(f"{what} must be {sign} {'integer' if integer else 'number'}, got {value!r}")
