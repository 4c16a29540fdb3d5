"""Batched drone state (a frozen dataclass, Brax-style) and its initialisation."""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch
from torch import Tensor

from fly360.errors import Fly360Error
from fly360.sim.config import SimConfig


def _map(obj: object, fn) -> object:
    """Apply ``fn`` to every tensor field of a dataclass (recursing into nested dataclasses)."""
    out = {}
    for f in fields(obj):
        x = getattr(obj, f.name)
        out[f.name] = fn(x) if isinstance(x, Tensor) else _map(x, fn)
    return type(obj)(**out)


@dataclass(frozen=True)
class DroneParams:
    """Per-environment randomised parameters, drawn once per episode."""

    k_thr: Tensor  # (B,) 1/s thrust filter rate
    drag: Tensor  # (B,) 1/s linear drag coefficient
    wind: Tensor  # (B, 3) m/s
    thrust_error: Tensor  # (B,) multiplicative factor on the realised thrust

    @staticmethod
    def sample(batch: int, cfg: SimConfig, *, generator: torch.Generator | None = None,
               device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32) -> DroneParams:  # fmt: skip
        """Draw parameters (nominal values when ``cfg.randomize`` is False)."""
        kw = {"device": device, "dtype": dtype}
        if not cfg.randomize:
            return DroneParams(
                k_thr=torch.full((batch,), cfg.k_thr_mean, **kw),
                drag=torch.full((batch,), cfg.drag_nominal, **kw),
                wind=torch.zeros(batch, 3, **kw),
                thrust_error=torch.ones(batch, **kw),
            )

        def randn(*shape: int) -> Tensor:
            return torch.randn(*shape, generator=generator, **kw)

        lo, hi = cfg.drag_range
        return DroneParams(
            k_thr=(cfg.k_thr_mean + cfg.k_thr_std * randn(batch)).clamp_min(cfg.k_thr_min),
            drag=lo + (hi - lo) * torch.rand(batch, generator=generator, **kw),
            wind=randn(batch, 3) * torch.tensor(cfg.wind_std, **kw),
            thrust_error=1.0 + cfg.thrust_error_std * randn(batch),
        )


@dataclass(frozen=True)
class DroneState:
    """State of B drones. All vectors are world frame (z up); every field is batched over dim 0."""

    p: Tensor  # (B, 3) position
    v: Tensor  # (B, 3) velocity
    a: Tensor  # (B, 3) realised acceleration of the last step
    thrust: Tensor  # (B, 3) filtered thrust (specific force, m/s^2); body up is its direction
    pending: Tensor  # (B, 3) commanded acceleration issued last step, applied by the next step (latency)
    yaw: Tensor  # (B,) heading, radians
    disturbance: Tensor  # (B, 3) Ornstein-Uhlenbeck acceleration disturbance
    params: DroneParams
    t: Tensor  # (B,) time since reset, s
    dt: Tensor  # (B,) duration of the last step (0 before the first)
    collision_time: Tensor  # (B,) accumulated time in collision (evaluation), s
    in_collision: Tensor  # (B,) bool: the last collision check found a penetration

    @property
    def batch_size(self) -> int:
        return self.p.shape[0]

    def detach(self) -> DroneState:
        """Same values, cut from the autograd graph (for truncated back-propagation through time)."""
        return _map(self, Tensor.detach)

    def to(self, device: torch.device | str) -> DroneState:
        return _map(self, lambda x: x.to(device))

    def index(self, idx: Tensor | slice | list[int]) -> DroneState:
        """Sub-batch of environments."""
        return _map(self, lambda x: x[idx])


def gravity_vector(cfg: SimConfig, like: Tensor) -> Tensor:
    """``(3,)`` gravity acceleration (0, 0, -g) with the dtype/device of ``like``."""
    return torch.tensor([0.0, 0.0, -cfg.gravity], dtype=like.dtype, device=like.device)


def realised_acceleration(
    thrust: Tensor, v: Tensor, disturbance: Tensor, params: DroneParams, cfg: SimConfig
) -> Tensor:
    """``thrust * thrust_error + g - drag (v - wind) + disturbance`` (the model's force balance)."""
    return (
        thrust * params.thrust_error[:, None]
        + gravity_vector(cfg, thrust)
        - params.drag[:, None] * (v - params.wind)
        + disturbance
    )


def reset(p: Tensor, cfg: SimConfig, *, v: Tensor | None = None, yaw: Tensor | None = None,
          params: DroneParams | None = None, generator: torch.Generator | None = None) -> DroneState:  # fmt: skip
    """Start B drones at positions ``p`` ``(B, 3)`` (dtype/device taken from it), commanding hover.

    The filtered thrust equals the hover command (``(0, 0, g)``) and nothing is pending, so with
    ``cfg.randomize=False`` and ``v=0`` the drone is at rest in equilibrium. ``yaw`` defaults to 0.
    Parameters are drawn with :meth:`DroneParams.sample` unless given.
    """
    if not isinstance(p, Tensor) or p.dim() != 2 or p.shape[1] != 3:
        raise Fly360Error(f"reset: p must be a (B, 3) tensor, got {getattr(p, 'shape', type(p))}")
    b, kw = p.shape[0], {"dtype": p.dtype, "device": p.device}
    v = torch.zeros(b, 3, **kw) if v is None else v.to(**kw)
    yaw = torch.zeros(b, **kw) if yaw is None else torch.as_tensor(yaw).to(**kw).expand(b)
    if v.shape != (b, 3):
        raise Fly360Error(f"reset: v must have shape ({b}, 3), got {tuple(v.shape)}")
    if params is None:
        params = DroneParams.sample(b, cfg, generator=generator, **kw)
    if cfg.randomize and cfg.ou_sigma > 0:  # start the disturbance from its stationary distribution
        disturbance = cfg.ou_sigma * torch.randn(b, 3, generator=generator, **kw)
    else:
        disturbance = torch.zeros(b, 3, **kw)
    thrust = -gravity_vector(cfg, p).expand(b, 3).clone()
    zeros = torch.zeros(b, **kw)
    return DroneState(
        p=p, v=v, a=realised_acceleration(thrust, v, disturbance, params, cfg), thrust=thrust,
        pending=torch.zeros(b, 3, **kw), yaw=yaw.clone(), disturbance=disturbance, params=params,
        t=zeros, dt=zeros.clone(), collision_time=zeros.clone(),
        in_collision=torch.zeros(b, dtype=torch.bool, device=p.device),
    )  # fmt: skip


def sample_dt(batch: int, cfg: SimConfig, *, generator: torch.Generator | None = None,
              device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32) -> Tensor:  # fmt: skip
    """Per-environment step durations ``(B,)``: N(dt_mean, dt_std) clipped at dt_min (fixed if not randomised)."""
    mean = torch.full((batch,), cfg.dt_mean, device=device, dtype=dtype)
    if not cfg.randomize or cfg.dt_std == 0:
        return mean
    return (mean + cfg.dt_std * torch.randn(batch, generator=generator, device=device, dtype=dtype)).clamp_min(
        cfg.dt_min
    )


__all__ = ["DroneParams", "DroneState", "gravity_vector", "realised_acceleration", "reset", "sample_dt"]
