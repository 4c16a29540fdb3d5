"""Gymnasium environments: ``Fly360Hover-v0``, ``Fly360Follow-v0``, ``Fly360Film-v0`` (and vector versions).

``gymnasium.make("Fly360Hover-v0", env="urban")`` or ``gymnasium.make_vec("Fly360Film-v0", num_envs=8,
vectorization_mode="vector_entry_point")`` once ``fly360.envs`` is imported.
"""

import gymnasium as gym

from fly360.envs.core import Fly360Env, Fly360VectorEnv

IDS = {"Fly360Hover-v0": "hover", "Fly360Follow-v0": "follow", "Fly360Film-v0": "film"}

for _id, _task in IDS.items():
    if _id not in gym.registry:
        gym.register(
            id=_id,
            entry_point="fly360.envs.core:Fly360Env",
            vector_entry_point="fly360.envs.core:Fly360VectorEnv",
            kwargs={"task": _task},
        )

__all__ = ["IDS", "Fly360Env", "Fly360VectorEnv"]
