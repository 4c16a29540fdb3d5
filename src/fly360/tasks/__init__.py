"""The benchmark tasks: hover, follow and film, in any world, batched over trials (docs/architecture.md).

``TaskSpec`` names a setting; :class:`TaskBatch` builds B trials of it (world, layout, launched obstacles)
and steps them with the simulator: ``reset()`` gives the controllers' :class:`~fly360.control.Situation`,
``advance(u, v_hat)`` runs one control step with collision response and returns a :class:`StepRecord`.
"""

from fly360.tasks.episode import StepRecord, TaskBatch
from fly360.tasks.layout import Layout
from fly360.tasks.placement import NoRoom
from fly360.tasks.spec import ENVS, TASKS, TaskSpec

__all__ = ["ENVS", "TASKS", "Layout", "NoRoom", "StepRecord", "TaskBatch", "TaskSpec"]
