"""What every policy shares: the input spec it declares, the depth encoding, and the recurrent-state API.

Policy I/O (docs/architecture.md, Policy input and output): encoded depth ``(B, C, H, W)`` for the policy's rig
(``C`` = number of views) and the 10-D observation ``[target velocity (3), velocity (3), up vector (3), safety
radius (1)]`` in the heading frame; output 6 numbers ``[u (3), v_hat (3)]``. The recurrent state is a tuple of
tensors, each with the batch in dim 0, so one :meth:`Policy.reset` serves every network (GRU ``(B, H)``, LSTM
``(B, L, H)``, none for the feed-forward head).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import torch
from torch import Tensor, nn

from fly360.cameras import Rig, make_rig
from fly360.errors import Fly360Error

OBS_DIM = 10
ACTION_DIM = 6
DEPTH_MIN, DEPTH_MAX = 0.3, 24.0

State = tuple[Tensor, ...]


def encode_depth(
    depth: Tensor, noise_std: float = 0.0, generator: torch.Generator | None = None, noise_block: int = 1
) -> Tensor:
    """Metric depth (m) -> policy input, ``3 / clamp(d, 0.3, 24) - 0.6`` (docs/architecture.md, Conventions).

    The trainer and every runtime call this before the policy. NaN/inf (no measurement) read as max range;
    the depth map is never normalised per frame. ``noise_std`` adds N(0, std) noise to the encoded value
    (0.02 in training), drawn from ``generator``. With ``noise_block = k`` one draw is shared by
    each k x k block of pixels: a network that max-pools its input by k then sees N(0, std) on each of its
    input pixels, where independent draws per pixel would reach it as the max of k * k of them (for k = 4: a
    bias of +1.77 std, and 0.55 of the spread). H and W must then be multiples of k.
    """
    # the in-place steps act on fresh tensors only and keep what autograd saved intact
    d = torch.nan_to_num(depth, nan=DEPTH_MAX, posinf=DEPTH_MAX, neginf=DEPTH_MIN).clamp_(DEPTH_MIN, DEPTH_MAX)
    x = torch.div(3.0, d).sub_(0.6)
    if noise_std <= 0:
        return x
    if noise_block == 1:
        return x.add_(torch.randn(x.shape, generator=generator, dtype=x.dtype, device=x.device), alpha=noise_std)
    k, (*lead, h, w) = int(noise_block), x.shape
    if k < 1 or h % k or w % k:
        raise Fly360Error(f"encode_depth: noise_block {noise_block} must be >= 1 and divide the image {h}x{w}")
    noise = torch.randn((*lead, h // k, w // k), generator=generator, dtype=x.dtype, device=x.device)
    return x.add_(noise[..., :, None, :, None].expand(*lead, h // k, k, w // k, k).reshape(x.shape), alpha=noise_std)


def block_max(x: Tensor, k: int) -> Tensor:
    """``max_pool2d(x, k)`` (stride k, no padding, a remainder row or column dropped) over the last two dims.

    Two reductions over reshaped views: on the CPU this is about 6x faster than ATen's ``max_pool2d`` on the
    one-channel 64x128 depth image (0.07 against 0.41 ms for 16 images), which was 3% of a ``quick`` training
    iteration. Same values; a gradient is shared among tied maxima instead of sent to one of them.
    """
    if k == 1:
        return x
    *lead, h, w = x.shape
    hk, wk = h // k, w // k
    if hk < 1 or wk < 1:
        raise Fly360Error(f"block_max: a {h}x{w} image has no full {k}x{k} block")
    x = x[..., : hk * k, : wk * k].reshape(*lead, hk, k, wk * k).amax(-2)
    return x.reshape(*lead, hk, wk, k).amax(-1)


class BlockMax(nn.Module):
    """:func:`block_max` as a layer (what a network pools its input with); ``kernel_size`` as ``nn.MaxPool2d``."""

    def __init__(self, kernel_size: int) -> None:
        super().__init__()
        self.kernel_size = int(kernel_size)

    def forward(self, x: Tensor) -> Tensor:
        return block_max(x, self.kernel_size)

    def extra_repr(self) -> str:
        return f"kernel_size={self.kernel_size}"


MODALITIES = ("depth", "rgb")


@dataclass(frozen=True)
class InputSpec:
    """The camera input a policy needs: rig name (``fly360.cameras.make_rig``), per-view size and FoV.

    ``modality``: ``"depth"`` (the default; the policy gets encoded metric depth, one channel per view) or
    ``"rgb"`` (the policy gets the rendered colour image, ``(B, 3 * views, H, W)`` in [0, 1], and does its own
    depth estimation, e.g. ``fly360-joint``).
    """

    rig: str
    height: int
    width: int
    channels: int
    fov_deg: float | None = None
    modality: str = "depth"

    def __post_init__(self) -> None:
        if self.modality not in MODALITIES:
            raise Fly360Error(f"input modality must be one of {', '.join(MODALITIES)}, got {self.modality!r}")

    def make_rig(self) -> Rig:
        """The :class:`fly360.cameras.Rig` the simulator must render for this policy."""
        return make_rig(self.rig, self.height, self.width, self.fov_deg)

    @property
    def depth_shape(self) -> tuple[int, int, int]:
        """Per-sample input shape ``(C, H, W)`` (the name predates RGB input: for ``rgb`` C is 3 per view)."""
        return (self.channels, self.height, self.width)

    def to_dict(self) -> dict[str, Any]:
        """Plain fields; ``modality`` only when not ``"depth"``, so checkpoints written before the field
        existed still match the spec their network builds."""
        d = asdict(self)
        if d["modality"] == "depth":
            del d["modality"]
        return d


class Policy(nn.Module):
    """Base class: ``forward(depth, obs, state) -> (action (B, 6), new_state)``.

    Subclasses set ``spec`` and implement :meth:`state_shapes` and :meth:`step`. ``name`` and ``overrides``
    are filled in by :func:`fly360.policies.build` so that a checkpoint can rebuild the same network.
    """

    spec: InputSpec
    state_names: tuple[str, ...] = ()

    def __init__(self) -> None:
        super().__init__()
        self.name = ""
        self.overrides: dict[str, Any] = {}

    def state_shapes(self) -> tuple[tuple[int, ...], ...]:
        """Per-sample shape of each state tensor (without the batch dim)."""
        return ()

    def initial_state(
        self, batch_size: int, device: torch.device | str | None = None, dtype: torch.dtype | None = None
    ) -> State:
        """Zero state for a fresh episode."""
        p = next(self.parameters())
        device = p.device if device is None else device
        dtype = p.dtype if dtype is None else dtype
        return tuple(torch.zeros(batch_size, *s, device=device, dtype=dtype) for s in self.state_shapes())

    @staticmethod
    def reset(state: State, done: Tensor) -> State:
        """Zero the state of the batch entries whose episode ended (``done``: ``(B,)`` bool or 0/1)."""
        keep = (~done.bool()).to(state[0].dtype) if state else None
        return tuple(s * keep.view(-1, *([1] * (s.dim() - 1))) for s in state)

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    @property
    def input_pool(self) -> int:
        """The factor by which the network max-pools its depth input before anything else (1: none)."""
        return 1

    def forward(self, depth: Tensor, obs: Tensor, state: State | None = None) -> tuple[Tensor, State]:
        self._check_inputs(depth, obs)
        if state is None:
            state = self.initial_state(depth.shape[0], depth.device, depth.dtype)
        state = tuple(state)
        self._check_state(state, depth.shape[0])
        return self.step(depth, obs, state)

    def step(self, depth: Tensor, obs: Tensor, state: State) -> tuple[Tensor, State]:
        raise NotImplementedError

    def _check_inputs(self, depth: Tensor, obs: Tensor) -> None:
        want = self.spec.depth_shape
        if depth.dim() != 4 or tuple(depth.shape[1:]) != want:
            what = "RGB" if self.spec.modality == "rgb" else "depth"
            raise Fly360Error(
                f"policy {self.name or type(self).__name__}: {what} must be (B, {', '.join(map(str, want))}) "
                f"for rig {self.spec.rig!r}, got {tuple(depth.shape)}"
            )
        if obs.dim() != 2 or obs.shape[1] != OBS_DIM or obs.shape[0] != depth.shape[0]:
            raise Fly360Error(
                f"policy {self.name}: observation must be (B, {OBS_DIM}) with B = {depth.shape[0]}, "
                f"got {tuple(obs.shape)}"
            )

    def _check_state(self, state: State, batch: int) -> None:
        shapes = self.state_shapes()
        got = tuple(tuple(s.shape) for s in state)
        want = tuple((batch, *s) for s in shapes)
        if got != want:
            raise Fly360Error(f"policy {self.name}: state must have shapes {want}, got {got}")


class StandIn(Policy):
    """A policy that runs another network's computation in another form (packed for CPU inference, an exported
    graph): it takes over the source's spec, names, state shapes, input pooling and parameter count, so the
    controllers, checkpoints and benchmarks see the source network."""

    def __init__(self, source: Policy) -> None:
        super().__init__()
        self.spec, self.state_names = source.spec, tuple(source.state_names)
        self.name, self.overrides = source.name, dict(source.overrides)
        self.source_state_shapes = tuple(source.state_shapes())
        self.pool, self.source_parameters = source.input_pool, source.num_parameters()

    def state_shapes(self) -> tuple[tuple[int, ...], ...]:
        return self.source_state_shapes

    @property
    def input_pool(self) -> int:
        return self.pool

    def num_parameters(self) -> int:
        """Parameter count of the source network (the weights here are packed buffers or an ONNX graph)."""
        return self.source_parameters
