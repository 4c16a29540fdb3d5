"""One control step of the differentiable point-mass drone (docs/architecture.md, Simulator), as a pure function."""

from __future__ import annotations

import torch
from torch import Tensor

from fly360.errors import Fly360Error
from fly360.geometry import heading_to_world, wrap_angle
from fly360.sim.config import SimConfig
from fly360.sim.state import DroneState, gravity_vector, realised_acceleration


class _ScaledGradient(torch.autograd.Function):
    """A copy of ``x`` whose gradient is multiplied by ``scale``: one op each way, where the equivalent
    ``x.detach() + (x - x.detach()) * scale`` records four (it runs twice per simulated step)."""

    @staticmethod
    def forward(ctx, x: Tensor, scale: Tensor) -> Tensor:  # type: ignore[override]
        ctx.save_for_backward(scale)
        return x.clone()

    @staticmethod
    def backward(ctx, grad: Tensor) -> tuple[Tensor, None]:  # type: ignore[override]
        (scale,) = ctx.saved_tensors
        return grad * scale, None


def scale_grad(x: Tensor, scale: Tensor | float) -> Tensor:
    """Identity on values; the gradient flowing back through ``x`` is multiplied by ``scale``.

    ``scale`` broadcasts against ``x`` (e.g. ``(B, 1)`` for ``(B, 3)``) and receives no gradient.
    """
    if not isinstance(scale, Tensor):
        scale = torch.as_tensor(scale, dtype=x.dtype, device=x.device)
    return _ScaledGradient.apply(x, scale.detach())


def _as_dt(dt: Tensor | float, state: DroneState) -> Tensor:
    b, kw = state.batch_size, {"dtype": state.p.dtype, "device": state.p.device}
    dt = torch.as_tensor(dt, **kw).detach()
    dt = dt.expand(b) if dt.dim() == 0 else dt
    if dt.shape != (b,):
        raise Fly360Error(f"step: dt must be a scalar or shape ({b},), got {tuple(dt.shape)}")
    if dt.device.type == "cpu" and not bool((dt > 0).all()):  # (not checked on GPUs: it would synchronise)
        raise Fly360Error("step: dt must be positive")
    return dt


def step(state: DroneState, action_u: Tensor, action_vhat: Tensor, yaw_command: Tensor | None,
         dt: Tensor | float, cfg: SimConfig, *, generator: torch.Generator | None = None) -> DroneState:  # fmt: skip
    """Advance B drones by ``dt`` (scalar or ``(B,)``, see :func:`fly360.sim.sample_dt`).

    ``action_u`` and ``action_vhat`` ``(B, 3)`` are heading-frame vectors computed from the current
    observation; their commanded acceleration ``k (u - v_hat)`` (rotated to world with the current yaw)
    takes effect at the next step, while this step executes the command issued at the previous one.
    ``yaw_command`` ``(B,)`` is used in ``cfg.yaw_mode == "track"`` and ignored in "fixed" mode.

    Gradients flow through every tensor; those through p and v are scaled by ``grad_decay ** dt`` per step.
    """
    b = state.batch_size
    for name, x in (("action_u", action_u), ("action_vhat", action_vhat)):
        if x.shape != (b, 3):
            raise Fly360Error(f"step: {name} must have shape ({b}, 3), got {tuple(x.shape)}")
    dt = _as_dt(dt, state)
    prm = state.params
    decay = (cfg.grad_decay**dt)[:, None]
    p, v = scale_grad(state.p, decay), scale_grad(state.v, decay)

    issued = heading_to_world(cfg.k * (action_u - action_vhat), state.yaw)
    # First-order thrust filter, discretised exactly: after time t the response is 1 - exp(-k_thr t).
    thrust_cmd = state.pending - gravity_vector(cfg, p)
    alpha = (1.0 - torch.exp(-prm.k_thr * dt))[:, None]
    thrust = state.thrust + alpha * (thrust_cmd - state.thrust)
    # Exact Ornstein-Uhlenbeck update of the acceleration disturbance.
    disturbance = state.disturbance
    if cfg.randomize and cfg.ou_sigma > 0:
        rho = torch.exp(-cfg.ou_theta * dt)[:, None]
        noise = torch.randn(b, 3, generator=generator, dtype=p.dtype, device=p.device)
        disturbance = rho * disturbance + cfg.ou_sigma * torch.sqrt(1.0 - rho * rho) * noise
    a_new = realised_acceleration(thrust, v, disturbance, prm, cfg)
    dt1 = dt[:, None]
    p_new = p + v * dt1 + 0.5 * state.a * dt1 * dt1
    v_new = v + 0.5 * (state.a + a_new) * dt1

    yaw = state.yaw
    if cfg.yaw_mode == "track":
        if yaw_command is None:
            raise Fly360Error("step: yaw_mode 'track' needs a yaw_command")
        gain = 1.0 - torch.exp(-cfg.yaw_rate * dt)
        yaw = wrap_angle(yaw + gain * wrap_angle(torch.as_tensor(yaw_command).to(yaw) - yaw))
    return DroneState(
        p=p_new, v=v_new, a=a_new, thrust=thrust, pending=issued, yaw=yaw, disturbance=disturbance,
        params=prm, t=state.t + dt, dt=dt, collision_time=state.collision_time, in_collision=state.in_collision,
    )  # fmt: skip
