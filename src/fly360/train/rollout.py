"""Closed-loop rollout of a policy through the differentiable simulator, and the paper's loss on it.

Per step: render the policy's rig at the drone's pose (not differentiated), run the network, advance the
dynamics (differentiable), move the obstacles, throw spheres whose time has come. The clearance of every
step is evaluated afterwards in one batched call (the nearest-point search is not differentiated anyway,
and one call over ``T x B`` environments costs far less than ``T`` small ones); moving obstacles are
recorded per step, so thrown spheres that were re-aimed mid-rollout are seen where they were.

With ``tbptt_window > 0`` the loss is back-propagated every window and the state is detached between
windows (truncated back-propagation through time); the previous window's last steps are passed as
detached context so the 30-step moving average and the jerk see across the cut. The window losses are
weighted by their share of the rollout, so the summed gradient is that of the whole-rollout mean when
the window covers the rollout.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields

import torch
from torch import Tensor

from fly360.control import PolicyController, Situation
from fly360.geometry import heading_to_world
from fly360.scene.primitives import SceneBatch
from fly360.sim import DroneState, SimConfig, clearance, reset, sample_dt, step
from fly360.sim.views import target_velocity
from fly360.train.episodes import KIND_NAMES, Episodes
from fly360.train.losses import LossWeights, rollout_loss

CLEARANCE_CHUNK = 4096  # environments per batched clearance call (bounds its memory)
_RECORDS = ("p_prev", "p_next", "v", "target", "u", "v_hat", "yaw", "dt")


@dataclass
class RolloutResult:
    terms: dict[str, float]  # weighted loss terms of the whole rollout (detached)
    distance: Tensor  # (T, B) clearance to the nearest obstacle (no margin), detached
    dt: Tensor  # (T, B)
    speed: Tensor  # (T, B)
    tracking_error: Tensor  # (T, B) |p - goal|
    steps: int
    final_state: DroneState | None = None  # detached

    def metrics(self, drone_radius: float, kind: Tensor | None = None) -> dict[str, float]:
        """Collision share (any contact), mean collision time (s), min clearance, mean speed."""
        hit = self.distance < drone_radius
        collided = hit.any(0).float()
        ctime = (hit.float() * self.dt).sum(0)
        out = {
            "success": float(1.0 - collided.mean()),
            "collision_time": float(ctime.mean()),
            "min_clearance": float(self.distance.min()),
            "mean_speed": float(self.speed.mean()),
            "tracking_error": float(self.tracking_error.mean()),
        }
        if kind is not None:
            for k, name in enumerate(KIND_NAMES):
                sel = kind == k
                if bool(sel.any()):
                    out[f"success_{name}"] = float(1.0 - collided[sel].mean())
        return out


def stack_scenes(scenes: list[SceneBatch]) -> SceneBatch:
    """``T`` scene batches of ``B`` environments as one batch of ``T * B`` (time-major)."""
    return SceneBatch(**{f.name: torch.cat([getattr(s, f.name) for s in scenes]) for f in fields(SceneBatch)})


def batched_clearance(
    p_prev: Tensor, p_next: Tensor, scenes: list[SceneBatch], dt: Tensor, v: Tensor
) -> tuple[Tensor, Tensor]:
    """Clearance ``(T, B)`` (differentiable through the positions) and approach speed ``(T, B)`` of a window."""
    t, b = p_prev.shape[:2]
    per = max(1, CLEARANCE_CHUNK // b)
    dist, approach = [], []
    for s in range(0, t, per):
        e = min(t, s + per)
        n = (e - s) * b
        cl = clearance(
            p_prev[s:e].reshape(n, 3), p_next[s:e].reshape(n, 3), stack_scenes(scenes[s:e]), dt=dt[s:e].reshape(n)
        )
        dist.append(cl.distance.reshape(e - s, b))
        approach.append(cl.approach_speed(v[s:e].reshape(n, 3)).reshape(e - s, b))
    return torch.cat(dist), torch.cat(approach)


def yaw_command(state: DroneState, goal: Tensor) -> Tensor:
    """Free-yaw strategy: face the goal while it is more than 1 m away, else the velocity, else hold."""
    with torch.no_grad():
        to_goal, v = goal - state.p, state.v
        far = torch.linalg.norm(to_goal[:, :2], dim=-1) > 1.0
        moving = torch.linalg.norm(v[:, :2], dim=-1) > 0.5
        yaw_goal = torch.atan2(to_goal[:, 1], to_goal[:, 0])
        yaw_vel = torch.atan2(v[:, 1], v[:, 0])
        return torch.where(far, yaw_goal, torch.where(moving, yaw_vel, state.yaw))


def run_rollout(
    controller: PolicyController,
    episodes: Episodes,
    sim: SimConfig,
    steps: int,
    *,
    generator: torch.Generator | None = None,
    weights: LossWeights | None = None,
    grad: bool = True,
    tbptt_window: int = 0,
    backward: Callable[[Tensor], None] | None = None,
) -> RolloutResult:
    """Roll ``episodes`` out for ``steps`` control steps.

    With ``grad`` the loss of each window is passed to ``backward`` (default ``Tensor.backward``); without,
    everything runs under ``no_grad`` (validation) and the loss terms are still reported.
    """
    backward = backward or (lambda loss: loss.backward())
    weights = weights or LossWeights()
    window = steps if tbptt_window <= 0 else min(tbptt_window, steps)
    context_len = weights.moving_average_steps - 1
    b = episodes.batch_size
    dev = episodes.start.device
    totals: dict[str, float] = {}
    logs: dict[str, list[Tensor]] = {"distance": [], "dt": [], "speed": [], "err": []}
    with torch.set_grad_enabled(grad):
        state = reset(episodes.start, sim, yaw=episodes.yaw, generator=generator)
        controller.reset(b)
        scenes, launcher = episodes.scenes, episodes.launcher
        scenes, launcher = launcher.update(scenes, state.t, state.p, state.v)
        goal = episodes.goal
        context: dict[str, Tensor] | None = None
        done = 0
        while done < steps:
            n = min(window, steps - done)
            rec: dict[str, list[Tensor]] = {k: [] for k in _RECORDS}
            rec_scenes: list[SceneBatch] = []
            for _ in range(n):
                sit = Situation(state, scenes, goal, episodes.max_speed, episodes.margin)
                u, v_hat = controller.act(sit)
                yaw_cmd = yaw_command(state, goal) if sim.yaw_mode == "track" else None
                dt = sample_dt(b, sim, generator=generator, device=dev)
                new = step(state, u, v_hat, yaw_cmd, dt, sim, generator=generator)
                scenes = scenes.moved(dt)
                goal = goal + episodes.goal_velocity * dt[:, None]
                rec["p_prev"].append(state.p)
                rec["p_next"].append(new.p)
                rec["v"].append(new.v)
                rec["target"].append(target_velocity(new, goal, episodes.max_speed).detach())
                rec["u"].append(u)
                rec["v_hat"].append(v_hat)
                rec["yaw"].append(state.yaw)
                rec["dt"].append(dt)
                rec_scenes.append(scenes)
                logs["err"].append(torch.linalg.norm(new.p - goal, dim=-1).detach())
                state = new
                scenes, launcher = launcher.update(scenes, state.t, state.p, state.v)
            seq = {k: torch.stack(v) for k, v in rec.items()}
            yaw = seq["yaw"].reshape(-1)  # heading frame -> world, all steps at once
            v_hat_world = heading_to_world(seq["v_hat"].reshape(-1, 3), yaw).reshape(n, b, 3)
            acc = heading_to_world(sim.k * (seq["u"] - seq["v_hat"]).reshape(-1, 3), yaw).reshape(n, b, 3)
            dist, approach = batched_clearance(seq["p_prev"], seq["p_next"], rec_scenes, seq["dt"], seq["v"])
            margin = episodes.margin[None, :]
            cols = {
                "velocity": seq["v"], "target_velocity": seq["target"], "clearance": dist - margin,
                "approach_speed": approach, "acceleration": acc, "velocity_estimate": v_hat_world,
                "dt": seq["dt"],
            }  # fmt: skip
            c = 0
            if context is not None:
                c = context["dt"].shape[0]
                cols = {k: torch.cat([context[k], x]) for k, x in cols.items()}
            terms = rollout_loss(**cols, weights=weights, context=c)
            share = n / steps
            if grad:
                backward(terms["total"] * share)
            for k, x in terms.items():
                totals[k] = totals.get(k, 0.0) + float(x.detach()) * share
            logs["distance"].append(dist.detach())
            logs["dt"].append(seq["dt"])
            logs["speed"].append(torch.linalg.norm(seq["v"].detach(), dim=-1))
            done += n
            if done < steps:  # cut the graph: the next window starts from detached state
                keep = min(context_len, cols["dt"].shape[0])
                context = {k: x[-keep:].detach() for k, x in cols.items()}
                state = state.detach()
                controller.detach_state()
    return RolloutResult(
        terms=totals, distance=torch.cat(logs["distance"]), dt=torch.cat(logs["dt"]), speed=torch.cat(logs["speed"]),
        tracking_error=torch.stack(logs["err"]), steps=steps, final_state=state.detach(),
    )  # fmt: skip
