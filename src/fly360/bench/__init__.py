"""The benchmark: protocol (one method on one setting, trials batched), metrics, suites, tables, replays.

``fly360 bench`` and ``fly360 replay`` drive it (:mod:`fly360.bench.cli`).
"""

from fly360.bench.metrics import episode_metrics, summarize
from fly360.bench.protocol import Run, Setting, load_results, run, save

__all__ = ["Run", "Setting", "episode_metrics", "load_results", "run", "save", "summarize"]
