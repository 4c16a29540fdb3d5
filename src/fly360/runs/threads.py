"""Thread settings of a long job: torch and the numba renderer share the cores."""

from __future__ import annotations

import torch


def set_threads(n: int) -> None:
    """Use ``n`` threads in torch and in the numba renderer alike.

    Both run OpenMP pools that spin while idle; left at their defaults on a small shared machine they
    fight for the cores (measured: a 2-thread iteration 5-10x slower than a 1-thread one on 2 busy cores).
    """
    torch.set_num_threads(n)
    try:
        import numba

        numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))
    except ImportError:  # pragma: no cover - numba is a dependency of the CPU renderer
        pass
