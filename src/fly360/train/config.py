"""Every hyper-parameter of a training run in one frozen dataclass, and the three presets.

``paper`` is the paper's setting (appendix "Training Details", ``spec/paper-tables/training.csv``) for a GPU;
``quick`` shrinks it to fit two CPU cores in 45 minutes; ``tiny`` runs in seconds (tests). Every change of
``quick`` against ``paper`` is listed in ``docs/training.md``. A config is plain data: it is written to the
run directory as JSON and compared field by field when a run is resumed.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from fly360.errors import Fly360Error, require_number
from fly360.policies import REGISTRY
from fly360.sim.obstacles import THROW_ELEVATION_BAND
from fly360.train.losses import LEADING_WINDOW_FORMS, LossWeights

YAW_STRATEGIES = ("fixed-random", "free")
# Options that lost their experiment (docs/experiments.md) and were removed, with the value that meant "off":
# a saved run that had them off still loads.
ANY = object()  # a retired option whose value never mattered once its switch was off
RETIRED: dict[str, Any] = {"init_seed": None, "lr_warmup": 0, "depth_noise_bank": False, "launch_miss": [0.0, 0.0],
                           "launch_straight_share": 0.0}  # fmt: skip
RETIRED_LOSS: dict[str, Any] = {"path": 0.0, "path_horizon": ANY, "pull": 0.0, "hover_tracking": 1.0}
DEVICES = ("cpu", "cuda")
PRESETS = ("paper", "quick", "distill", "tiny")
TRAINERS = ("bptt", "distill")
Range = tuple[float, float]


@dataclass(frozen=True)
class TrainConfig:
    """One training run. Ranges ``(lo, hi)`` are sampled uniformly per episode."""

    # --- what is trained ---
    method: str = "fly360"
    policy_overrides: dict[str, Any] = field(default_factory=dict)  # fly360.policies.build keyword arguments
    rig: str | None = None  # if given, must equal the rig the method declares (a guard for scripted sweeps)
    init_from: str | None = None  # policy checkpoint to fine-tune from (same network), instead of a fresh init
    yaw: str = "fixed-random"  # "fixed-random": psi ~ U[-pi, pi) held; "free": heading turns toward the goal
    seed: int = 0  # initial weights, episodes, dt and depth noise
    preset: str = "custom"  # the preset it came from (bookkeeping)
    # --- optimisation (paper) ---
    iterations: int = 7500  # gradient steps (the paper: 5-10k)
    batch_size: int = 64  # episodes per iteration and rank
    rollout_steps: int = 600  # control steps per episode (15 Hz)
    lr: float = 1e-3  # AdamW learning rate at the start of the cosine schedule
    lr_final_ratio: float = 0.01  # cosine schedule ends at lr * ratio
    weight_decay: float = 0.01  # AdamW default
    grad_clip: float = 1.0  # max global gradient norm (0: off; not in the paper)
    ema_decay: float = 0.0  # >0: also keep (and ship) an exponential moving average of the weights with this decay
    loss: LossWeights = field(default_factory=LossWeights)  # coefficients of the paper's objective
    # --- memory ---
    tbptt_window: int = 0  # >0: back-propagate in windows of this many steps (state detached between them)
    grad_checkpoint: bool = False  # recompute each step's network activations in the backward pass
    # --- simulation and rendering ---
    device: str = "cpu"  # "cpu" or "cuda"
    threads: int = 0  # torch and numba threads (0: their defaults); 1 per process on a small shared CPU
    render_backend: str = "cpu"  # fly360.render backend ("torch" on a GPU)
    max_range: float = 30.0  # m, what a ray that hits nothing reads
    depth_noise: float = 0.02  # N(0, .) on the encoded depth
    depth_noise_pooled: bool = False  # one noise draw per block the network max-pools (False: per rendered pixel)
    randomize_dynamics: bool = True  # dt jitter, drag, wind, thrust rate/error, OU disturbance
    grad_decay: float = 0.4  # per-second factor on the gradient through p and v (0.4: halved after 0.76 s)
    # --- episodes ---
    world_density: Range = (0.5, 1.0)  # generate("train", seed, density)
    episode_mix: tuple[float, float, float] = (0.5, 0.25, 0.25)  # hover, goal flight, moving goal
    margin: Range = (0.1, 0.3)  # per-episode safety margin r (m), observed by the policy
    max_speed: Range = (1.0, 3.0)  # per-episode clip of the target velocity (m/s)
    goal_distance: Range = (6.0, 20.0)  # goal flights: goal this far from the start (m)
    goal_speed: Range = (0.5, 2.0)  # moving goals (m/s)
    launch_count: tuple[int, int] = (1, 4)  # spheres thrown at the drone per episode (again and again)
    launch_speed: Range = (1.5, 6.0)  # m/s
    launch_radius: Range = (0.2, 0.5)  # m
    launch_distance: Range = (3.0, 6.0)  # start distance from the drone (m)
    launch_pause: Range = (0.0, 1.5)  # s between a sphere's pass and its next throw
    launch_elevation: Range = THROW_ELEVATION_BAND  # degrees above the horizon (validation keeps the default)
    launch_homing: Range = (0.0, 0.0)  # m: a sphere farther than this re-aims at the drone every step (0: straight)
    # --- validation (fixed seeds, no gradient) ---
    val_every: int = 100  # iterations (0: never)
    val_batch: int = 32  # hover with thrown spheres, and goal flights (with the same spheres)
    val_goal_share: float = 0.5  # share of goal flights in the validation batch
    val_steps: int = 450  # control steps per validation episode
    val_launch_count: int = 3  # the benchmark's easiest hover setting: 3 spheres of 0.3 m at 2.5 m/s
    val_launch_speed: float = 2.5  # m/s
    val_launch_radius: float = 0.3  # m
    val_launch_distance: float = 8.0  # m, the benchmark's throw distance
    drone_radius: float = 0.15  # collision radius for the success rate
    # --- teacher-student distillation (trainer "distill", fly360.train.distill) ---
    trainer: str = "bptt"  # "bptt": the paper's loss back-propagated through the simulator; "distill": DAgger
    distill_rounds: int = 6  # rounds of data collection, each followed by iterations / rounds imitation steps
    distill_episodes: int = 256  # training episodes collected per round
    distill_steps: int = 200  # control steps per collected episode
    distill_beta: float = 1.0  # the teacher's share of the commands in round 0, falling linearly to 0 in the last
    distill_window: int = 32  # steps per training window (truncated back-propagation through time)
    distill_burn_in: int = 8  # leading steps of a window that only warm up the recurrent state
    distill_max_steps: int = 2_000_000  # bound of the aggregated dataset in steps (the oldest rounds go first)
    distill_accel_weight: float = 1.0  # Huber weight on the acceleration command k (u - v_hat)
    distill_velocity_weight: float = 1.0  # Huber weight on the velocity estimate v_hat
    # --- bookkeeping ---
    checkpoint_minutes: float = 5.0  # wall-clock minutes between checkpoints
    tensorboard: bool = False  # also write TensorBoard scalars

    def __post_init__(self) -> None:
        _validate(self)

    def replace(self, **changes: Any) -> TrainConfig:
        """A copy with some fields changed (validated again)."""
        unknown = sorted(set(changes) - {f.name for f in fields(self)})
        if unknown:
            raise Fly360Error(f"unknown training option(s) {', '.join(unknown)}; options: {', '.join(field_names())}")
        if "loss" in changes:
            changes = {**changes, "loss": _with_loss_weights(self.loss, changes["loss"])}
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @staticmethod
    def from_dict(data: dict[str, Any]) -> TrainConfig:
        data = dict(data)
        names = set(field_names())
        _drop_retired(data, RETIRED, "training option")
        if isinstance(data.get("loss"), dict):
            data["loss"] = dict(data["loss"])
            _drop_retired(data["loss"], RETIRED_LOSS, "loss weight")
        unknown = sorted(set(data) - names)
        if unknown:
            raise Fly360Error(f"training config has unknown field(s) {', '.join(unknown)}")
        if isinstance(data.get("loss"), dict):
            data["loss"] = LossWeights(**data["loss"])
        for f in fields(TrainConfig):  # JSON turns tuples into lists
            if isinstance(data.get(f.name), list):
                data[f.name] = tuple(data[f.name])
        return TrainConfig(**data)

    @property
    def yaw_mode(self) -> str:
        """The simulator's yaw mode for this strategy."""
        return "fixed" if self.yaw == "fixed-random" else "track"


def _drop_retired(data: dict[str, Any], retired: dict[str, Any], what: str) -> None:
    """Remove the retired options of a saved config that were off; refuse one that was on."""
    for name, off in retired.items():
        if name in data:
            value = data.pop(name)
            if isinstance(value, tuple):  # a config built in memory rather than read from JSON
                value = list(value)
            if off is not ANY and value != off:
                raise Fly360Error(f"training config uses {what} {name} = {value!r}, which fly360 no longer has "
                                  "(docs/experiments.md says why)")  # fmt: skip


def _with_loss_weights(current: LossWeights, change: LossWeights | dict[str, Any]) -> LossWeights:
    """``change`` itself, or ``current`` with the weights a dict names (``--set 'loss={"path": 1.5}'``)."""
    if not isinstance(change, dict):
        return change
    unknown = sorted(set(change) - set(current.as_dict()))
    if unknown:
        raise Fly360Error(f"unknown loss weight(s) {', '.join(unknown)}; weights: {', '.join(current.as_dict())}")
    return dataclasses.replace(current, **change)


def field_names() -> list[str]:
    return [f.name for f in fields(TrainConfig)]


def _validate(c: TrainConfig) -> None:
    if c.method not in REGISTRY:
        raise Fly360Error(f"unknown method {c.method!r}: use --method with one of {', '.join(REGISTRY)}")
    if c.yaw not in YAW_STRATEGIES:
        raise Fly360Error(f"unknown yaw strategy {c.yaw!r}: use --yaw with one of {', '.join(YAW_STRATEGIES)}")
    if c.device not in DEVICES:
        raise Fly360Error(f"unknown device {c.device!r}: use --device with one of {', '.join(DEVICES)}")
    if c.init_from is not None and (not isinstance(c.init_from, str) or not c.init_from):
        raise Fly360Error(f"training option init_from must be a checkpoint directory, got {c.init_from!r}")
    for name in ("iterations", "batch_size", "rollout_steps", "val_batch", "val_steps"):
        require_number(getattr(c, name), f"training option {name}", positive=True, integer=True)
    for name in ("tbptt_window", "val_every", "threads", "val_launch_count", "seed"):
        require_number(getattr(c, name), f"training option {name}", integer=True)
    for name in ("lr", "max_range", "val_launch_speed", "val_launch_radius", "val_launch_distance", "drone_radius",
                 "checkpoint_minutes"):  # fmt: skip
        require_number(getattr(c, name), f"training option {name}", positive=True)
    if not (isinstance(c.ema_decay, int | float) and 0.0 <= c.ema_decay < 1.0):
        raise Fly360Error(f"training option ema_decay must be in [0, 1) (0: off), got {c.ema_decay!r}")
    if not (isinstance(c.grad_decay, int | float) and 0.0 < c.grad_decay <= 1.0):
        raise Fly360Error(f"training option grad_decay must be in (0, 1] (1: no decay), got {c.grad_decay!r}")
    require_number(c.val_goal_share, "training option val_goal_share")
    if not 0.0 <= c.val_goal_share <= 1.0:
        raise Fly360Error(f"training option val_goal_share must be in [0, 1], got {c.val_goal_share!r}")
    for name in ("lr_final_ratio", "weight_decay", "grad_clip", "depth_noise"):
        require_number(getattr(c, name), f"training option {name}")
    for f in fields(c):  # the switches: every option whose default is true or false
        if isinstance(f.default, bool) and not isinstance(getattr(c, f.name), bool):
            raise Fly360Error(f"training option {f.name} must be true or false, got {getattr(c, f.name)!r}")
    for f in fields(c):
        value = getattr(c, f.name)
        if f.name in ("episode_mix", "launch_elevation") or not (isinstance(value, tuple) and len(value) == 2):
            continue
        lo, hi = value
        if not (isinstance(lo, int | float) and isinstance(hi, int | float) and 0 <= lo <= hi):
            raise Fly360Error(
                f"training option {f.name} must be a range (low, high) with 0 <= low <= high, got {value}"
            )
    if c.launch_speed[0] <= 0 or c.launch_radius[0] <= 0 or c.launch_distance[0] <= 0:
        raise Fly360Error("training options launch_speed, launch_radius and launch_distance must be positive ranges")
    lo, hi = c.launch_elevation
    if not (isinstance(lo, int | float) and isinstance(hi, int | float) and -90 <= lo <= hi <= 90):
        raise Fly360Error(
            f"training option launch_elevation must be degrees (low, high) with -90 <= low <= high <= 90, "
            f"got {c.launch_elevation}"
        )
    if c.world_density[0] <= 0:
        raise Fly360Error(f"training option world_density must be a positive range, got {c.world_density}")
    mix = c.episode_mix
    if len(mix) != 3 or min(mix) < 0 or sum(mix) <= 0:
        raise Fly360Error(f"episode_mix must be three non-negative shares (hover, goal, moving goal), got {mix}")
    form = c.loss.tracking_form
    if form in LEADING_WINDOW_FORMS:
        if c.tbptt_window > 0:
            raise Fly360Error(
                f"loss tracking_form {form!r} needs the whole rollout: drop tbptt_window (or set it to 0)"
            )
        if min(c.rollout_steps, c.val_steps) < c.loss.moving_average_steps:
            raise Fly360Error(
                f"loss tracking_form {form!r} needs rollout_steps and val_steps of at least "
                f"{c.loss.moving_average_steps} (its window), got {c.rollout_steps} and {c.val_steps}"
            )
    if c.trainer not in TRAINERS:
        raise Fly360Error(f"unknown trainer {c.trainer!r}: one of {', '.join(TRAINERS)}")
    for name in ("distill_rounds", "distill_episodes", "distill_steps", "distill_window", "distill_max_steps"):
        require_number(getattr(c, name), f"training option {name}", positive=True, integer=True)
    require_number(c.distill_burn_in, "training option distill_burn_in", integer=True)
    for name in ("distill_beta", "distill_accel_weight", "distill_velocity_weight"):
        require_number(getattr(c, name), f"training option {name}")
    if c.distill_beta > 1.0:
        raise Fly360Error(f"training option distill_beta must be in [0, 1], got {c.distill_beta!r}")
    if c.trainer == "distill" and c.distill_rounds > c.iterations:
        raise Fly360Error(f"distill_rounds ({c.distill_rounds}) cannot exceed iterations ({c.iterations})")
    if c.render_backend not in ("cpu", "torch"):
        raise Fly360Error(f"render_backend must be 'cpu' or 'torch', got {c.render_backend!r}")


# Per-method network sizes of the CPU presets: (quick, tiny). The paper preset uses every factory's defaults.
_SMALL_NETS: dict[str, tuple[dict[str, Any], dict[str, Any]]] = {
    "fly360": ({"height": 64, "width": 128, "pool": 4, "hidden": 128}, {"height": 16, "width": 32, "hidden": 32}),
    "fly360-planar": (
        {"height": 64, "width": 128, "pool": 4, "hidden": 128},
        {"height": 16, "width": 32, "hidden": 32},
    ),
    "fly360-joint": (
        {"height": 64, "width": 128, "pool": 4, "hidden": 128},
        {"height": 16, "width": 32, "hidden": 32, "depth_channels": [8, 12, 16]},
    ),
    "zhang2025-cnn": ({"hidden": 128}, {"height": 24, "width": 32, "pool": 2, "hidden": 32}),
    # the ViT baselines see a 30x45 pinhole in the CPU presets (2 degrees per pixel; the paper's 60x90 costs
    # 15-20 s per quick iteration here)
    "vit-lstm": ({"height": 30, "width": 45}, {}),
    "vit-fc": ({"height": 30, "width": 45}, {}),
    # the multi-view rigs are pooled to about fly360's quick angular resolution (11.25 degrees per pixel):
    # cube faces 90/8 = 11.25, fisheyes 210/16 = 13.1
    "cube6": ({"size": 32, "pool": 4, "hidden": 128}, {"size": 16, "hidden": 32}),
    "fisheye4": ({"size": 32, "pool": 2, "hidden": 128}, {"size": 16, "hidden": 32}),
}


def preset(name: str, method: str = "fly360", **changes: Any) -> TrainConfig:
    """The named preset for ``method``, with ``changes`` applied (any :class:`TrainConfig` field)."""
    if name not in PRESETS:
        raise Fly360Error(f"unknown preset {name!r}: use --preset with one of {', '.join(PRESETS)}")
    if method not in REGISTRY:
        raise Fly360Error(f"unknown method {method!r}: use --method with one of {', '.join(REGISTRY)}")
    quick_net, tiny_net = _SMALL_NETS.get(method, ({}, {}))
    base: dict[str, Any] = {"method": method, "preset": name}
    if name == "paper":
        base.update(device="cuda", render_backend="torch", grad_checkpoint=True, val_every=100)
    elif name == "quick":
        # each setting's experiment is in docs/experiments.md (its table "current quick setting")
        base.update(
            policy_overrides=quick_net, iterations=750, batch_size=16, rollout_steps=128, val_every=50,
            val_batch=16, val_steps=225, checkpoint_minutes=3.0, threads=1, episode_mix=(0.7, 0.15, 0.15),
            launch_count=(3, 5), launch_speed=(2.0, 4.5), launch_distance=(5.0, 9.0), launch_homing=(2.0, 3.5),
            launch_elevation=(-10.0, 25.0), loss=LossWeights(tracking_form="lineage"),
        )  # fmt: skip
    elif name == "distill":
        # the quick preset's network, input and training worlds, taught by the oracle instead of the paper's loss
        # (docs/training.md, "Teacher-student training"); one process on both cores
        base.update(
            policy_overrides=quick_net, trainer="distill", iterations=1200, batch_size=128, val_every=300,
            distill_rounds=8, distill_episodes=512,
            val_batch=16, val_steps=225, checkpoint_minutes=3.0, threads=2, episode_mix=(0.7, 0.15, 0.15),
            launch_count=(3, 5), launch_speed=(2.0, 4.5), launch_distance=(5.0, 9.0), launch_homing=(2.0, 3.5),
            launch_elevation=(-10.0, 25.0),
        )  # fmt: skip
    else:
        base.update(
            policy_overrides=tiny_net, iterations=3, batch_size=2, rollout_steps=12, val_every=2, val_batch=2,
            val_steps=10, world_density=(0.3, 0.3), checkpoint_minutes=60.0, threads=1,
        )  # fmt: skip
    if "loss" in changes:
        changes = {**changes, "loss": _with_loss_weights(base.get("loss", LossWeights()), changes["loss"])}
    base.update(changes)
    try:
        return TrainConfig(**base)
    except TypeError as exc:
        raise Fly360Error(f"bad training option: {exc}; options: {', '.join(field_names())}") from None
