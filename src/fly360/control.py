"""Controllers: what turns the drone's situation into a velocity command, for training, benchmark and flight.

A controller gets a :class:`~fly360.sim.views.Situation` (drone state, world, goal, limits) and returns
heading-frame ``(u, v_hat)`` (docs/architecture.md, Policy input and output): the simulator then commands
``k (u - v_hat)``. The learned policies are wrapped by :class:`PolicyController`, which renders the policy's own
camera rig, encodes the depth and keeps the recurrent state; privileged reference controllers (benchmark)
implement the same interface.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Protocol

import torch
from torch import Tensor

from fly360.geometry import world_to_heading
from fly360.policies import Policy, State, encode_depth
from fly360.render import render
from fly360.scene.distance import nearest_obstacle, signed_distance
from fly360.scene.primitives import PAD_POSITION, SceneBatch
from fly360.sim import DroneState, camera_pose, heading_velocity
from fly360.sim.views import Situation, target_velocity


class Controller(Protocol):
    def reset(self, batch_size: int, done: Tensor | None = None) -> None:
        """Start new episodes (all of them, or those where ``done`` is true)."""

    def act(self, situation: Situation) -> tuple[Tensor, Tensor]:
        """Heading-frame ``(u, v_hat)``, each ``(B, 3)``."""


@dataclass
class RenderSettings:
    max_range: float = 30.0  # beyond the encoding's 24 m clamp, so far obstacles read as "far"
    depth_noise: float = 0.0  # std of N(0, .) added to the encoded depth (0.02 in training)
    depth_noise_pooled: bool = False  # one noise draw per block the network max-pools, not per rendered pixel
    backend: str = "cpu"  # fly360.render backend


class PolicyController:
    """A policy network in closed loop: render its rig at the drone's pose, encode, step the network."""

    def __init__(
        self, policy: Policy, settings: RenderSettings | None = None, generator: torch.Generator | None = None
    ) -> None:
        self.policy = policy
        self.settings = settings or RenderSettings()
        self.rig = policy.spec.make_rig()
        self.generator = generator  # the depth noise's; the trainer sets a fresh one per iteration
        self.hidden: State | None = None
        self.last_depth: Tensor | None = None  # (B, V, H, W) metres, for logging and videos
        self.checkpoint = False  # training: recompute the network's activations in backward (saves memory)

    def reset(self, batch_size: int, done: Tensor | None = None) -> None:
        if done is None or self.hidden is None:
            p = next(self.policy.parameters())
            self.hidden = self.policy.initial_state(batch_size, p.device, p.dtype)
        else:
            self.hidden = Policy.reset(self.hidden, done)

    def detach_state(self) -> None:
        """Cut the recurrent state from the graph (truncated back-propagation through time)."""
        if self.hidden is not None:
            self.hidden = tuple(h.detach() for h in self.hidden)

    @property
    def wants_rgb(self) -> bool:
        """The policy takes the colour image (``InputSpec.modality == "rgb"``) instead of depth."""
        return self.policy.spec.modality == "rgb"

    def perceive(self, situation: Situation) -> Tensor:
        """The policy's camera input at the drone's current pose: metric depth ``(B, V, H, W)``, or for an
        RGB-input policy the colour image ``(B, 3 V, H, W)`` in [0, 1] (its rendered depth goes to
        ``last_depth``)."""
        position, rotation = camera_pose(situation.state)
        s = self.settings
        out = render(situation.scenes, self.rig, position, rotation, s.max_range, rgb=self.wants_rgb, backend=s.backend)
        if not self.wants_rgb:
            return out.depth
        self.last_depth = out.depth
        b, v, h, w, _ = out.rgb.shape
        return out.rgb.permute(0, 1, 4, 2, 3).reshape(b, 3 * v, h, w)

    def act(self, situation: Situation, depth: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """One decision; ``depth`` (metres) may come from another source (perception backend, real camera).
        For an RGB-input policy ``depth`` is the ``(B, 3, H, W)`` colour image instead (fed as it is)."""
        if self.hidden is None:
            self.reset(situation.state.batch_size)
        depth = self.perceive(situation) if depth is None else depth
        p = next(self.policy.parameters())
        if self.wants_rgb:
            x = depth.to(p.device, p.dtype)
        else:
            self.last_depth = depth.detach()
            block = self.policy.input_pool if self.settings.depth_noise_pooled else 1
            x = encode_depth(depth.to(p.device, p.dtype), self.settings.depth_noise, self.generator, block)
        obs = situation.observation().to(p.device, p.dtype)
        if self.checkpoint and torch.is_grad_enabled():
            from torch.utils.checkpoint import checkpoint

            out, self.hidden = checkpoint(self.policy, x, obs, self.hidden, use_reentrant=False)
        else:
            out, self.hidden = self.policy(x, obs, self.hidden)
        out = out.to(situation.state.p.dtype)
        return out[:, :3], out[:, 3:]


class GoalTracker:
    """``no-avoid`` reference: flies the target velocity toward the goal, blind to obstacles."""

    def reset(self, batch_size: int, done: Tensor | None = None) -> None:
        pass

    def act(self, situation: Situation) -> tuple[Tensor, Tensor]:
        s = situation.state
        u = world_to_heading(target_velocity(s, situation.goal, situation.max_speed), s.yaw)
        return u, heading_velocity(s)


def acceleration_command(state: DroneState, accel: Tensor, k: float) -> tuple[Tensor, Tensor]:
    """``(u, v_hat)`` that make the simulator command exactly the world-frame ``accel`` ``(B, 3)``:
    ``v_hat`` is the true heading-frame velocity and ``u = v_hat + accel / k``, so ``k (u - v_hat) = accel``."""
    v_hat = heading_velocity(state)
    return v_hat + world_to_heading(accel, state.yaw) / k, v_hat


class CircleTracker:
    """``circling`` reference: blind to obstacles, it flies a horizontal circle around the goal.

    Spheres are thrown at where the drone would be if it flew straight on (``fly360.sim.obstacles.launch_toward``),
    so a drone that keeps turning is missed by many of them without seeing anything. This reference measures how
    much of a benchmark setting's success rate motion alone buys. Per environment, a set point runs round the
    goal at ``speed``; the commanded acceleration (:func:`acceleration_command`) is its centripetal acceleration
    plus a PD pull onto it (``gain`` per s on position and velocity errors).
    """

    def __init__(self, radius: float = 0.6, speed: float = 0.9, gain: float = 2.0, k: float = 1.0) -> None:
        if not (radius > 0 and speed > 0 and gain > 0 and k > 0):
            raise ValueError(f"circling: radius, speed, gain, k must be positive, got {radius}, {speed}, {gain}, {k}")
        self.radius, self.speed, self.gain, self.k = float(radius), float(speed), float(gain), float(k)

    def reset(self, batch_size: int, done: Tensor | None = None) -> None:
        pass

    def act(self, situation: Situation) -> tuple[Tensor, Tensor]:
        s = situation.state
        omega = self.speed / self.radius
        phase = omega * s.t
        zero = torch.zeros_like(phase)
        radial = torch.stack([torch.cos(phase), torch.sin(phase), zero], -1)
        tangent = torch.stack([-torch.sin(phase), torch.cos(phase), zero], -1)
        position_error = situation.goal + self.radius * radial - s.p
        velocity_error = self.speed * tangent - s.v
        accel = -omega * self.speed * radial + self.gain * (position_error + velocity_error)
        return acceleration_command(s, accel, self.k)


@dataclass
class OracleSettings:
    """Gains of the privileged reference; accelerations in m/s^2, times in s, distances in m."""

    gain: float = 1.5  # 1/s, velocity tracking toward the clipped goal velocity
    horizon: float = 2.5  # look-ahead for moving obstacles
    margin: float = 0.6  # wanted miss distance beyond both radii
    hold: float = 2.0  # within hold * (radii + margin) of a sphere's course, goal tracking cannot pull back in
    dodge: float = 14.0  # acceleration away from a predicted hit at zero miss distance
    static_range: float = 1.0  # repulsion from static geometry inside this clearance
    static_gain: float = 12.0
    damping: float = 4.0  # 1/s, on the velocity toward a near static obstacle
    max_acceleration: float = 12.0
    dodge_floor: float = 2.0  # below this height above the ground, dodges never point down
    route: bool = True  # steer the goal velocity round static geometry (sampled straight flights)
    route_horizon: float = 1.5  # s, look-ahead of each candidate flight
    route_clearance: float = 0.5  # m, wanted gap between the drone's sphere and static geometry along it
    route_steps: int = 6  # samples per candidate flight


class OracleController:
    """``oracle`` reference: sees every obstacle's position and velocity (privileged; no camera).

    An acceleration-level potential field on top of goal tracking: each moving sphere whose relative
    straight-line motion passes within ``radius + drone_radius + margin`` inside the horizon pushes the drone
    along the miss vector (sideways when head-on), more strongly the closer and sooner the miss; static
    geometry within ``static_range`` repels along its normal with damping. The acceleration is issued as
    ``u = v + a / k`` with ``v_hat = v`` (exact velocity), so the simulator commands exactly ``a``.
    """

    def __init__(self, settings: OracleSettings | None = None, drone_radius: float = 0.15, k: float = 1.0) -> None:
        self.settings = settings or OracleSettings()
        self.drone_radius, self.k = drone_radius, k

    def reset(self, batch_size: int, done: Tensor | None = None) -> None:
        pass

    @torch.no_grad()
    def act(self, situation: Situation) -> tuple[Tensor, Tensor]:
        s, st, scenes = self.settings, situation.state, situation.scenes
        p, v = st.p, st.v
        wanted = target_velocity(st, situation.goal, situation.max_speed)
        if s.route:
            wanted = self.route(st, wanted, scenes)
        acc = s.gain * (wanted - v)

        # Moving spheres: closest approach of the relative straight-line motion.
        valid, _, _ = scenes.masks()
        w = v[:, None] - scenes.sphere_velocity.to(p.dtype)
        moving = valid & (scenes.sphere_velocity.abs().sum(-1) > 1e-6)
        rel = p[:, None] - scenes.sphere_center.to(p.dtype)
        tca = (-(rel * w).sum(-1) / (w * w).sum(-1).clamp_min(1e-9)).clamp(0.0, s.horizon)
        miss = rel + w * tca[..., None]
        dist = torch.linalg.norm(miss, dim=-1)
        reach = scenes.sphere_radius.to(p.dtype) + self.drone_radius + s.margin
        threat = moving & (dist < reach)
        side = torch.linalg.cross(w, torch.tensor([0.0, 0.0, 1.0], dtype=p.dtype).expand_as(w), dim=-1)
        side = torch.where(torch.linalg.norm(side, dim=-1, keepdim=True) > 1e-6, side, torch.ones_like(side))
        away = torch.where(dist[..., None] > 1e-3, miss, side)
        ground = torch.where(scenes.has_ground, scenes.ground_z, torch.full_like(scenes.ground_z, -1e9)).to(p.dtype)
        height = p[:, 2] - ground
        low = (height < s.dodge_floor)[:, None, None]
        away = torch.cat([away[..., :2], torch.where(low, away[..., 2:].clamp(min=0.0), away[..., 2:])], -1)
        # Never dodge into nearby static geometry: drop the part of the escape that points into it.
        near = nearest_obstacle(p[:, None], scenes)
        d, n = near.distance[:, 0] - self.drone_radius, near.normal[:, 0]
        walled = ((d < 2.0 * s.static_range) & (near.velocity[:, 0].abs().sum(-1) == 0))[:, None, None]
        into = (away * n[:, None]).sum(-1, keepdim=True).clamp(max=0.0)
        away = torch.where(walled, away - into * n[:, None], away)
        away = torch.where(torch.linalg.norm(away, dim=-1, keepdim=True) > 1e-6, away, side)
        away = away / torch.linalg.norm(away, dim=-1, keepdim=True).clamp_min(1e-9)
        # While a sphere is (nearly) on course, the goal must not pull the drone back onto its line.
        watch = (moving & (dist < s.hold * reach) & (tca < s.horizon))[..., None]
        pull = (acc[:, None] * away).sum(-1, keepdim=True).clamp(max=0.0)  # (B, Ns, 1) goal pull into the line
        acc = acc - (pull * away * watch).sum(1)
        urgency = (1.0 - dist / reach).clamp(0.0, 1.0) * (1.0 - tca / s.horizon).clamp(0.2, 1.0)
        acc = acc + s.dodge * (urgency * threat)[..., None].mul(away).sum(1)

        # Static geometry (and anything else close): repulsion with damping of the approach.
        close = (d < s.static_range) & torch.isfinite(d)
        approach = ((v - near.velocity[:, 0]) * n).sum(-1).clamp(max=0.0)
        push = s.static_gain * (s.static_range - d).clamp(min=0.0) - s.damping * approach
        acc = acc + torch.where(close[:, None], push[:, None] * n, torch.zeros_like(acc))

        gap = height - self.drone_radius
        floor = s.static_gain * (s.static_range - gap).clamp(min=0.0) - s.damping * v[:, 2].clamp(max=0.0)
        acc[:, 2] = acc[:, 2] + torch.where(gap < s.static_range, floor, torch.zeros_like(floor))
        norm = torch.linalg.norm(acc, dim=-1, keepdim=True)
        acc = acc * (s.max_acceleration / norm.clamp_min(1e-9)).clamp(max=1.0)
        return acceleration_command(st, acc, self.k)

    def route(self, state: DroneState, wanted: Tensor, scenes: SceneBatch) -> Tensor:
        """The candidate velocity ``(B, 3)`` nearest ``wanted`` whose flight keeps ``route_clearance`` from the
        static geometry over ``route_horizon``; where none does, the one that keeps the largest gap.

        Candidates turn ``wanted`` by up to 180 degrees in azimuth and 25 degrees in elevation, at its speed and
        half of it, plus hovering in place. Each flight starts from the current velocity and relaxes to the
        candidate with the tracking ``gain``, so a drone already heading into a tree sees that it must turn
        early. Moving spheres are left to the dodge."""
        s = self.settings
        static = _static(scenes)
        # ``wanted`` itself is candidate 0 at cost 0: where its flight is clear it wins, and only the blocked
        # environments need the other candidates (the same choice, several times cheaper in open space).
        blocked = self._gaps(state.p, state.v, wanted[:, None], static)[:, 0] < s.route_clearance
        if not bool(blocked.any()):
            return wanted
        idx = blocked.nonzero()[:, 0]
        sub = wanted[idx]
        cand = _candidates(sub)  # (b, C, 3)
        gap = self._gaps(state.p[idx], state.v[idx], cand, static.index(idx))
        cost = ((cand - sub[:, None]) ** 2).sum(-1)
        cost = torch.where(gap >= s.route_clearance, cost, 1e6 - gap.clamp(max=1e3))
        out = wanted.clone()
        out[idx] = cand[torch.arange(len(idx)), cost.argmin(1)]
        return out

    def _gaps(self, p: Tensor, v: Tensor, cand: Tensor, static: SceneBatch) -> Tensor:
        """``(B, C)``: the smallest gap between the drone's sphere and static geometry along each candidate's
        flight (from velocity ``v``, relaxing to the candidate with the tracking gain, over the horizon)."""
        s = self.settings
        tau = torch.linspace(s.route_horizon / s.route_steps, s.route_horizon, s.route_steps, dtype=p.dtype)
        relax = ((1.0 - torch.exp(-s.gain * tau)) / s.gain)[None, None, :, None]
        drift = (v[:, None] - cand)[:, :, None] * relax  # the velocity still relaxing toward the candidate
        flight = p[:, None, None] + cand[:, :, None] * tau[None, None, :, None] + drift
        b, c = cand.shape[:2]
        return signed_distance(flight.reshape(b, -1, 3), static).reshape(b, c, -1).amin(-1) - self.drone_radius


_AZIMUTHS = torch.deg2rad(torch.tensor([0.0, 15, -15, 30, -30, 45, -45, 60, -60, 90, -90, 120, -120, 150, -150, 180]))
_ELEVATIONS = torch.deg2rad(torch.tensor([0.0, 25.0, -25.0]))


def _candidates(wanted: Tensor) -> Tensor:
    """``(B, C, 3)`` velocities: ``wanted`` turned in azimuth and elevation, at full and half speed, and zero."""
    speed = torch.linalg.norm(wanted, dim=-1)
    heading = torch.atan2(wanted[:, 1], wanted[:, 0])
    climb = torch.atan2(wanted[:, 2], torch.linalg.norm(wanted[:, :2], dim=-1))
    az = heading[:, None, None] + _AZIMUTHS.to(wanted)[None, :, None]  # (B, A, 1)
    el = (climb[:, None, None] + _ELEVATIONS.to(wanted)[None, None, :]).clamp(-1.2, 1.2)  # (B, 1, E)
    az, el = torch.broadcast_tensors(az, el)  # (B, A, E)
    unit = torch.stack([torch.cos(el) * torch.cos(az), torch.cos(el) * torch.sin(az), torch.sin(el)], -1)
    unit = unit.reshape(wanted.shape[0], -1, 3)
    full = unit * speed[:, None, None]
    return torch.cat([wanted[:, None], full, 0.5 * full, torch.zeros_like(wanted[:, None])], 1)


def _static(scenes: SceneBatch) -> SceneBatch:
    """``scenes`` with every moving sphere parked out of the world."""
    moving = scenes.sphere_velocity.abs().sum(-1, keepdim=True) > 1e-6
    return replace(scenes, sphere_center=torch.where(moving, torch.full_like(scenes.sphere_center, PAD_POSITION),
                                                     scenes.sphere_center))  # fmt: skip
