"""The shared number check behind every option and weight validation."""

import numpy as np
import pytest

from fly360.errors import Fly360Error, require_number


@pytest.mark.parametrize("value", [0, 2.5, np.float32(1.0), np.int64(3)])
def test_finite_non_negative_numbers_pass(value: object) -> None:
    require_number(value, "option x")


@pytest.mark.parametrize(
    ("value", "kwargs", "message"),
    [(-1, {}, "option x must be a non-negative number, got -1"), (float("nan"), {}, "non-negative number, got nan"),
     (float("inf"), {}, "got inf"), (True, {}, "got True"), ("1", {}, "got '1'"),
     (0, {"positive": True}, "option x must be a positive number, got 0"),
     (2.5, {"integer": True}, "option x must be a non-negative integer, got 2.5"),
     (0, {"positive": True, "integer": True}, "must be a positive integer, got 0")],
)  # fmt: skip
def test_bad_numbers_are_named(value: object, kwargs: dict, message: str) -> None:
    with pytest.raises(Fly360Error, match=message.replace("(", r"\(")):
        require_number(value, "option x", **kwargs)
