"""Batched differentiable drone simulator: state, step, clearance, collision response (docs/architecture.md, Simulator).

Brax-like: :class:`DroneState` is an immutable batch of B drones and every function is pure::

    cfg = SimConfig()
    state = reset(p0, cfg, yaw=yaw0, generator=g)
    dt = sample_dt(B, cfg, generator=g)
    state = step(state, u, v_hat, yaw_command, dt, cfg, generator=g)
    scenes = scenes.moved(dt)
    cl = clearance(p_prev, state.p, scenes, dt=dt)       # training loss terms
    state = resolve_collisions(state, scenes, 0.15, p_prev=p_prev)  # evaluation
"""

from fly360.sim.clearance import Clearance, clearance
from fly360.sim.collision import resolve_collisions
from fly360.sim.config import SimConfig
from fly360.sim.dynamics import scale_grad, step
from fly360.sim.state import DroneParams, DroneState, reset, sample_dt
from fly360.sim.views import OBSERVATION_SIZE, attitude, camera_pose, heading_velocity, observation, up_vector

__all__ = [
    "OBSERVATION_SIZE",
    "Clearance",
    "DroneParams",
    "DroneState",
    "SimConfig",
    "attitude",
    "camera_pose",
    "clearance",
    "heading_velocity",
    "observation",
    "reset",
    "resolve_collisions",
    "sample_dt",
    "scale_grad",
    "step",
    "up_vector",
]
