"""Drone dynamics against closed-form solutions and finite differences."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch

from fly360.errors import Fly360Error
from fly360.geometry import heading_to_world, rot_z
from fly360.sim import (
    DroneParams,
    DroneState,
    SimConfig,
    attitude,
    camera_pose,
    heading_velocity,
    observation,
    reset,
    sample_dt,
    step,
    up_vector,
)

F64 = torch.float64
G = 9.80665
NOMINAL = SimConfig(randomize=False)


def _params(b: int, *, k_thr: float = 12.0, drag: float = 0.0) -> DroneParams:
    return DroneParams(
        k_thr=torch.full((b,), k_thr, dtype=F64),
        drag=torch.full((b,), drag, dtype=F64),
        wind=torch.zeros(b, 3, dtype=F64),
        thrust_error=torch.ones(b, dtype=F64),
    )


def test_free_fall_matches_closed_form() -> None:
    """Zero thrust (commanded acceleration -g, thrust already zero), no drag: p = p0 + v0 t - g t^2 / 2."""
    b = 3
    p0 = torch.tensor([[0.0, 0.0, 50.0], [1.0, -2.0, 10.0], [5.0, 5.0, 0.0]], dtype=F64)
    v0 = torch.tensor([[0.0, 0.0, 0.0], [2.0, 1.0, 3.0], [-1.0, 0.5, 10.0]], dtype=F64)
    state = reset(p0, NOMINAL, v=v0, yaw=torch.tensor([0.0, 1.0, -2.5], dtype=F64), params=_params(b))
    gvec = torch.tensor([0.0, 0.0, -G], dtype=F64)
    state = replace(state, thrust=torch.zeros(b, 3, dtype=F64), pending=gvec.expand(b, 3), a=gvec.expand(b, 3))
    u = torch.tensor([0.0, 0.0, -G], dtype=F64).expand(b, 3)  # a_cmd = k (u - v_hat) = -g: zero thrust
    gen = torch.Generator().manual_seed(0)
    dts = sample_dt(b, SimConfig(), generator=gen, dtype=F64)  # jittered, different per env
    t = torch.zeros(b, dtype=F64)
    for _ in range(40):
        state = step(state, u, torch.zeros(b, 3, dtype=F64), None, dts, NOMINAL)
        t = t + dts
    expected_p = p0 + v0 * t[:, None] + 0.5 * gvec * (t * t)[:, None]
    assert torch.allclose(state.p, expected_p, atol=1e-10, rtol=0)
    assert torch.allclose(state.v, v0 + gvec * t[:, None], atol=1e-10, rtol=0)
    assert torch.allclose(state.t, t)
    assert torch.allclose(up_vector(state), torch.tensor([0.0, 0.0, 1.0], dtype=F64).expand(b, 3))  # fallback


def test_hover_stays_put() -> None:
    b = 4
    p0 = torch.randn(b, 3, dtype=F64, generator=torch.Generator().manual_seed(1))
    state = reset(p0, NOMINAL, yaw=torch.linspace(-3, 3, b, dtype=F64))
    zero = torch.zeros(b, 3, dtype=F64)
    for _ in range(150):
        state = step(state, zero, heading_velocity(state), None, NOMINAL.dt_mean, NOMINAL)
    assert torch.allclose(state.p, p0, atol=1e-12, rtol=0)
    assert torch.allclose(state.v, zero, atol=1e-12)
    assert torch.allclose(up_vector(state), torch.tensor([0.0, 0.0, 1.0], dtype=F64).expand(b, 3))


def _randomised(b: int, seed: int) -> tuple[SimConfig, DroneState, torch.Generator]:
    cfg = SimConfig(ou_sigma=0.0)  # parameters, wind, thrust error and dt jitter random; no OU noise
    gen = torch.Generator().manual_seed(seed)
    yaw = (torch.rand(b, generator=gen, dtype=F64) - 0.5) * 2 * math.pi
    return cfg, reset(torch.zeros(b, 3, dtype=F64), cfg, yaw=yaw, generator=gen), gen


def test_steady_velocity_open_loop_drag_balance() -> None:
    """Constant u and v_hat: thrust -> k R(u - v_hat) + g_up, and a = 0 gives
    v = wind + (e (k R(u - v_hat) + g_up) - g_up) / c (latency and thrust lag do not change it)."""
    b = 6
    cfg, state, gen = _randomised(b, 2)
    u = torch.randn(b, 3, generator=gen, dtype=F64)
    v_hat = 0.5 * torch.randn(b, 3, generator=gen, dtype=F64)
    for _ in range(600):
        state = step(state, u, v_hat, None, sample_dt(b, cfg, generator=gen, dtype=F64), cfg)
    prm = state.params
    g_up = torch.tensor([0.0, 0.0, G], dtype=F64)
    a_cmd = cfg.k * heading_to_world(u - v_hat, state.yaw)
    expected = prm.wind + (prm.thrust_error[:, None] * (a_cmd + g_up) - g_up) / prm.drag[:, None]
    assert torch.allclose(state.v, expected, atol=1e-4, rtol=0)
    assert state.a.abs().max() < 1e-4


def test_steady_velocity_closed_loop_in_wind() -> None:
    """v_hat = true velocity: e k (u - v) + (e - 1) g_up - c (v - wind) = 0."""
    b = 6
    cfg, state, gen = _randomised(b, 3)
    u = torch.randn(b, 3, generator=gen, dtype=F64)
    for _ in range(300):
        state = step(state, u, heading_velocity(state), None, sample_dt(b, cfg, generator=gen, dtype=F64), cfg)
    prm = state.params
    e, c = prm.thrust_error[:, None], prm.drag[:, None]
    g_up = torch.tensor([0.0, 0.0, G], dtype=F64)
    u_w = heading_to_world(u, state.yaw)
    expected = (e * cfg.k * u_w + (e - 1) * g_up + c * prm.wind) / (e * cfg.k + c)
    assert torch.allclose(state.v, expected, atol=1e-6, rtol=0)


def test_latency_and_thrust_lag_time_constant() -> None:
    """A step command takes effect one step later, then thrust follows 1 - exp(-k_thr t)."""
    b, k_thr, dt = 2, 7.5, 1.0 / 15.0  # time constant 1 / k_thr = 2 steps
    yaw = torch.tensor([0.5, -2.0], dtype=F64)
    state = reset(torch.zeros(b, 3, dtype=F64), NOMINAL, yaw=yaw, params=_params(b, k_thr=k_thr))
    u = torch.tensor([[2.0, 0.0, 0.0], [1.0, -1.0, 0.5]], dtype=F64)
    a_cmd = heading_to_world(u, yaw)  # k = 1
    zero = torch.zeros(b, 3, dtype=F64)
    g_up = torch.tensor([0.0, 0.0, G], dtype=F64)
    for n in range(1, 25):
        state = step(state, u, zero, None, dt, NOMINAL)
        frac = 1.0 - math.exp(-k_thr * (n - 1) * dt)  # the command issued at step 1 acts from step 2 on
        assert torch.allclose(state.thrust - g_up, a_cmd * frac, atol=1e-12)
        assert torch.allclose(state.a, a_cmd * frac, atol=1e-12)  # no drag, unit thrust error
        if n == 3:  # one time constant after the command took effect
            assert torch.allclose(state.thrust - g_up, a_cmd * (1 - math.exp(-1)), atol=1e-12)


def test_yaw_fixed_and_tracking() -> None:
    b, dt = 3, 1.0 / 15.0
    yaw0 = torch.tensor([0.0, 3.0, -1.0], dtype=F64)
    target = torch.tensor([1.0, -3.0, -1.0], dtype=F64)  # env 1 takes the short way across +-pi
    zero = torch.zeros(b, 3, dtype=F64)
    held = reset(torch.zeros(b, 3, dtype=F64), NOMINAL, yaw=yaw0)
    cfg = SimConfig(randomize=False, yaw_mode="track", yaw_rate=2.0)
    track = reset(torch.zeros(b, 3, dtype=F64), cfg, yaw=yaw0)
    err0 = torch.remainder(target - yaw0 + math.pi, 2 * math.pi) - math.pi
    for n in range(1, 31):
        held = step(held, zero, zero, target, dt, NOMINAL)
        track = step(track, zero, zero, target, dt, cfg)
        err = torch.remainder(target - track.yaw + math.pi, 2 * math.pi) - math.pi
        assert torch.allclose(err, err0 * math.exp(-2.0 * n * dt), atol=1e-12)
    assert torch.equal(held.yaw, yaw0)
    assert track.yaw[1] < 0  # wrapped through pi instead of turning the long way
    with pytest.raises(Fly360Error, match="yaw_command"):
        step(track, zero, zero, None, dt, cfg)


def _rollout(state: DroneState, us: torch.Tensor, vhs: torch.Tensor, dts: torch.Tensor, cfg: SimConfig, seed: int):
    gen = torch.Generator().manual_seed(seed)  # same OU noise on every call: a deterministic function
    for k in range(us.shape[0]):
        state = step(state, us[k], vhs[k], torch.full((state.batch_size,), 0.7, dtype=F64), dts[k], cfg, generator=gen)
    return state


def test_gradients_match_finite_differences_without_decay() -> None:
    cfg = SimConfig(grad_decay=1.0, yaw_mode="track")
    b, n = 2, 6
    gen = torch.Generator().manual_seed(4)
    base = reset(torch.randn(b, 3, generator=gen, dtype=F64), cfg, generator=gen)
    dts = torch.stack([sample_dt(b, cfg, generator=gen, dtype=F64) for _ in range(n)])
    us = torch.randn(n, b, 3, generator=gen, dtype=F64, requires_grad=True)
    vhs = torch.randn(n, b, 3, generator=gen, dtype=F64, requires_grad=True)
    v0 = torch.randn(b, 3, generator=gen, dtype=F64, requires_grad=True)
    w = torch.randn(3, b, 3, generator=gen, dtype=F64)

    def loss(us: torch.Tensor, vhs: torch.Tensor, v0: torch.Tensor) -> torch.Tensor:
        s = _rollout(replace(base, v=v0), us, vhs, dts, cfg, seed=9)
        return (
            (w[0] * s.p).sum()
            + (w[1] * s.v).sum()
            + (w[2] * s.a).sum()
            + (observation(s, 0 * s.p, 1.0, 0.2) ** 2).sum()
        )

    assert torch.autograd.gradcheck(loss, (us, vhs, v0), eps=1e-6, atol=1e-7)


def _pack(s: DroneState) -> torch.Tensor:
    return torch.cat([s.p, s.v, s.a, s.thrust, s.pending], -1)[0]


def _unpack(z: torch.Tensor, base: DroneState) -> DroneState:
    p, v, a, thrust, pending = z.reshape(1, 5, 3).unbind(1)
    return replace(base, p=p, v=v, a=a, thrust=thrust, pending=pending)


def test_gradient_decay_scales_p_and_v_per_step() -> None:
    """Back-propagated Jacobian = product over steps of (finite-difference step Jacobian) x diag(0.4^dt on p, v)."""
    cfg = SimConfig(randomize=False, drag_nominal=0.4)
    n = 5
    gen = torch.Generator().manual_seed(6)
    base = reset(torch.randn(1, 3, generator=gen, dtype=F64), cfg, yaw=torch.tensor([0.3], dtype=F64))
    base = replace(base, v=torch.randn(1, 3, generator=gen, dtype=F64))
    dts = torch.tensor([0.06, 0.07, 0.065, 0.08, 0.055], dtype=F64)
    us, vhs = torch.randn(n, 1, 3, generator=gen, dtype=F64), torch.randn(n, 1, 3, generator=gen, dtype=F64)

    def run(z: torch.Tensor) -> torch.Tensor:
        return _pack(_rollout(_unpack(z, base), us, vhs, dts[:, None], cfg, seed=0))

    z0 = _pack(base)
    backprop = torch.autograd.functional.jacobian(run, z0)
    expected = torch.eye(15, dtype=F64)
    z = z0
    for k in range(n):

        def one(z: torch.Tensor, k: int = k) -> torch.Tensor:
            return _pack(step(_unpack(z, base), us[k], vhs[k], None, dts[k : k + 1], cfg))

        jac = torch.stack([(one(z + 1e-6 * e) - one(z - 1e-6 * e)) / 2e-6 for e in torch.eye(15, dtype=F64)], 1)
        decay = torch.ones(15, dtype=F64)
        decay[:6] = 0.4 ** dts[k]
        expected = jac @ torch.diag(decay) @ expected
        z = one(z)
    assert torch.allclose(backprop, expected, atol=1e-7)
    assert torch.allclose(run(z0), z, atol=1e-12)  # the decay leaves values unchanged
    # position only feeds position: its gradient is exactly the product of the decay factors
    assert torch.allclose(backprop[:3, :3], torch.eye(3, dtype=F64) * 0.4 ** dts.sum())


def test_observation_and_camera_pose() -> None:
    yaw = torch.tensor([math.pi / 2, 0.0], dtype=F64)
    state = reset(torch.tensor([[0.0, 0.0, 1.0], [1.0, 1.0, 1.0]], dtype=F64), NOMINAL, yaw=yaw)
    state = replace(state, v=torch.tensor([[0.0, 1.0, 0.0], [0.5, 0.0, 0.0]], dtype=F64))
    goal = torch.tensor([[0.0, 10.0, 1.0], [1.5, 1.0, 1.0]], dtype=F64)
    obs = observation(state, goal, 2.0, torch.tensor([0.2, 0.3], dtype=F64))
    expected = torch.tensor(
        [[2.0, 0, 0, 1.0, 0, 0, 0, 0, 1, 0.2], [0.5, 0, 0, 0.5, 0, 0, 0, 0, 1, 0.3]], dtype=F64
    )  # heading frame: goal ahead (clipped to 2 m/s in env 0, 0.5 m away in env 1)
    assert obs.shape == (2, 10) and torch.allclose(obs, expected, atol=1e-12)
    pos, rot = camera_pose(state)
    assert torch.equal(pos, state.p) and torch.allclose(rot, rot_z(yaw), atol=1e-12)
    # tilted thrust: body z follows the thrust, heading keeps the yaw, rotation is proper
    tilted = replace(state, thrust=torch.tensor([[1.0, 0.0, 9.0], [0.0, -2.0, 9.0]], dtype=F64))
    r = attitude(tilted)
    assert torch.allclose(r[..., 2], tilted.thrust / tilted.thrust.norm(dim=-1, keepdim=True))
    assert torch.allclose(r @ r.transpose(1, 2), torch.eye(3, dtype=F64).expand(2, 3, 3), atol=1e-12)
    assert torch.allclose(torch.linalg.det(r), torch.ones(2, dtype=F64))
    heading = torch.stack([torch.cos(yaw), torch.sin(yaw)], -1)
    side = torch.stack([-torch.sin(yaw), torch.cos(yaw)], -1)
    assert torch.allclose((r[:, :2, 0] * side).sum(-1), torch.zeros(2, dtype=F64), atol=1e-12)
    assert ((r[:, :2, 0] * heading).sum(-1) > 0).all()
    tilt = observation(tilted, goal, 2.0, 0.2)[:, 6:9]
    assert torch.allclose(tilt.norm(dim=-1), torch.ones(2, dtype=F64))


def test_randomised_parameters_and_dt_distribution() -> None:
    cfg = SimConfig()
    gen = torch.Generator().manual_seed(7)
    prm = DroneParams.sample(20000, cfg, generator=gen, dtype=F64)
    assert abs(prm.k_thr.mean() - 12.0) < 0.05 and abs(prm.k_thr.std() - 1.2) < 0.05
    assert prm.drag.min() >= 0.3 and prm.drag.max() <= 0.45 and abs(prm.drag.mean() - 0.375) < 0.005
    assert torch.allclose(prm.wind.std(0), torch.tensor([1.0, 1.0, 0.2], dtype=F64), rtol=0.05)
    assert abs(prm.thrust_error.std() - 0.01) < 0.001
    dt = sample_dt(20000, cfg, generator=gen, dtype=F64)
    assert abs(dt.mean() - 1 / 15) < 2e-4 and abs(dt.std() - 0.1 / 15) < 2e-4 and (dt > 0).all()
    assert torch.equal(sample_dt(3, NOMINAL), torch.full((3,), 1 / 15))


def test_ou_disturbance_is_stationary() -> None:
    cfg = SimConfig(drag_range=(0.0, 0.0), wind_std=(0.0, 0.0, 0.0), thrust_error_std=0.0, k_thr_std=0.0)
    gen = torch.Generator().manual_seed(8)
    b = 4000
    state = reset(torch.zeros(b, 3, dtype=F64), cfg, generator=gen)
    zero = torch.zeros(b, 3, dtype=F64)
    for _ in range(30):
        state = step(state, zero, zero, None, 1 / 15, cfg, generator=gen)
    assert abs(state.disturbance.std() - cfg.ou_sigma) < 0.01
    assert abs(state.disturbance.mean()) < 0.01


def test_bad_input_refused() -> None:
    state = reset(torch.zeros(2, 3), NOMINAL)
    zero = torch.zeros(2, 3)
    with pytest.raises(Fly360Error, match="action_u"):
        step(state, torch.zeros(3, 3), zero, None, 0.1, NOMINAL)
    with pytest.raises(Fly360Error, match="dt"):
        step(state, zero, zero, None, torch.zeros(2), NOMINAL)
    with pytest.raises(Fly360Error, match="dt"):
        step(state, zero, zero, None, torch.ones(5), NOMINAL)
    with pytest.raises(Fly360Error, match="yaw_mode"):
        SimConfig(yaw_mode="free")
    with pytest.raises(Fly360Error, match=r"\(B, 3\)"):
        reset(torch.zeros(3), NOMINAL)


def test_one_step_integration_by_hand() -> None:
    """p += v dt + a_old dt^2 / 2 and v += (a_old + a_new) dt / 2, with a_new from the filtered thrust."""
    b, dt = 1, 0.07
    prm = DroneParams(
        k_thr=torch.tensor([10.0], dtype=F64),
        drag=torch.tensor([0.4], dtype=F64),
        wind=torch.tensor([[1.0, -0.5, 0.1]], dtype=F64),
        thrust_error=torch.tensor([1.02], dtype=F64),
    )
    state = reset(torch.tensor([[1.0, 2.0, 3.0]], dtype=F64), NOMINAL, v=torch.tensor([[0.5, -1.0, 0.2]], dtype=F64),
                  params=prm)  # fmt: skip
    a_old = torch.tensor([[0.3, 0.1, -0.2]], dtype=F64)
    pending = torch.tensor([[1.0, 0.0, -0.5]], dtype=F64)
    state = replace(state, a=a_old, pending=pending)
    new = step(state, torch.zeros(b, 3, dtype=F64), torch.zeros(b, 3, dtype=F64), None, dt, NOMINAL)
    g_up = torch.tensor([0.0, 0.0, G], dtype=F64)
    thrust = g_up + pending * (1 - math.exp(-10.0 * dt))  # from the hover thrust toward pending + g_up
    a_new = 1.02 * thrust - g_up - 0.4 * (state.v - prm.wind)
    assert torch.allclose(new.thrust, thrust, atol=1e-12)
    assert torch.allclose(new.a, a_new, atol=1e-12)
    assert torch.allclose(new.p, state.p + state.v * dt + 0.5 * a_old * dt * dt, atol=1e-12)
    assert torch.allclose(new.v, state.v + 0.5 * (a_old + a_new) * dt, atol=1e-12)


def test_state_utilities_and_device() -> None:
    device = "cuda" if torch.cuda.is_available() else "cpu"
    cfg = SimConfig()
    gen = torch.Generator(device=device).manual_seed(0)
    state = reset(torch.zeros(4, 3, device=device), cfg, generator=gen)
    u = torch.ones(4, 3, device=device, requires_grad=True)
    state = step(state, u, torch.zeros(4, 3, device=device), None, sample_dt(4, cfg, generator=gen, device=device), cfg,
                 generator=gen)  # fmt: skip
    state = step(state, u, torch.zeros(4, 3, device=device), None, 1 / 15, cfg, generator=gen)
    # latency: the first action reaches the velocity after two steps and the position after three
    assert state.v.requires_grad and not state.p.requires_grad and state.p.device.type == torch.device(device).type
    cut = state.detach()
    assert not cut.p.requires_grad and not cut.params.k_thr.requires_grad and torch.equal(cut.p, state.p)
    sub = state.index([1, 3])
    assert (
        sub.batch_size == 2
        and torch.equal(sub.v, state.v[[1, 3]])
        and torch.equal(sub.params.wind, state.params.wind[[1, 3]])
    )
    assert state.to("cpu").p.device.type == "cpu"
