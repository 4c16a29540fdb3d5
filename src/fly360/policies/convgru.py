"""Conv encoder -> (visual + observation projection) -> GRUCell -> linear head: Fly360 and the CNN baselines.

One class serves the paper's three conv tables (Fly360, forward-view, multi-view); they differ only in the
layer list, the hidden size, the padding and the input spec. Structure (the lineage's):
``z = act(W_v flatten(enc(depth)) + W_o obs); h = GRUCell(z, h); out = head(act(h))``, LeakyReLU(0.05),
head weights scaled by 0.01 at init so a fresh policy commands ~0.

``motion_lag = L > 0`` (not in the paper, off by default) gives the encoder a second channel per view: the
change of the (pooled) encoded depth over the last L steps, so that an obstacle coming nearer stands out
from static clutter at the first layer instead of only through the GRU. The last L frames are then part of
the recurrent state.
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from fly360.errors import Fly360Error
from fly360.policies.base import ACTION_DIM, OBS_DIM, BlockMax, InputSpec, Policy, State
from fly360.spherical import SphereConv2d, SphericalPad

Padding = Literal["sphere", "zeros", "none"]
PADDINGS = ("sphere", "zeros", "none")
LayerDef = tuple[Literal["sphere", "conv"], int, int, int]  # (kind, out_channels, kernel, stride)
NEG_SLOPE = 0.05


def _conv(in_ch: int, out_ch: int, k: int, s: int, padding: Padding) -> list[nn.Module]:
    p = (k - 1) // 2  # "same" for odd kernels; the 2x2 stride-2 layer needs none
    if padding == "sphere" and p > 0:
        return [SphericalPad(p), nn.Conv2d(in_ch, out_ch, k, s)]
    return [nn.Conv2d(in_ch, out_ch, k, s, padding=p if padding == "zeros" else 0)]


def motion_input(x: Tensor, history: State, lag: int) -> tuple[Tensor, State]:
    """Encoder input ``[x, x - x_{t-lag}]`` from the encoded depth ``x`` ``(B, C, H, W)`` and the frame history
    ``(past (B, lag, C, H, W), frames (B, 1))``; returns it and the updated history. ``lag = 0``: ``x`` itself.

    ``frames`` counts the frames held since the episode began (a reset zeroes it): until ``lag`` are held the
    change reads 0, so a fresh episode sees no motion that is not there.
    """
    if lag == 0:
        return x, ()
    past, frames = history
    full = (frames >= lag).view(-1, 1, 1, 1)
    lagged = torch.where(full, past[:, 0], x)
    past = torch.cat([past[:, 1:], x[:, None]], 1)
    return torch.cat([x, x - lagged], 1), (past, (frames + 1).clamp_max(lag))


class ConvGRUPolicy(Policy):
    state_names = ("h",)

    def __init__(
        self, spec: InputSpec, layers: list[LayerDef], hidden: int, padding: Padding = "sphere", pool: int = 1,
        motion_lag: int = 0,
    ) -> None:  # fmt: skip
        super().__init__()
        if padding not in PADDINGS:
            raise Fly360Error(f"padding must be one of {', '.join(PADDINGS)}, got {padding!r}")
        if hidden < 1 or pool < 1 or motion_lag < 0:
            raise Fly360Error(f"hidden and pool must be >= 1 and motion_lag >= 0, got {hidden}, {pool}, {motion_lag}")
        self.spec, self.hidden, self.motion_lag = spec, hidden, motion_lag
        if motion_lag:
            self.state_names = ("h", "past", "frames")
        # max of the encoded 3/d = nearest obstacle per block; kept outside ``encoder`` so weight names do not
        # depend on the pooling
        self.pool = BlockMax(pool) if pool > 1 else nn.Identity()
        mods: list[nn.Module] = []
        ch, h, w = spec.channels * (2 if motion_lag else 1), spec.height // pool, spec.width // pool
        self.input_shape = (ch, h, w)  # what the encoder takes
        for kind, out_ch, k, s in layers:
            if kind == "sphere":
                mods.append(SphereConv2d(ch, out_ch, k, s, height=h, width=w))
                h, w = h // s, w // s
            else:
                mods += _conv(ch, out_ch, k, s, padding)
                h, w = _out(h, k, s, padding), _out(w, k, s, padding)
            if h < 1 or w < 1:
                raise Fly360Error(f"input {spec.height}x{spec.width} is too small for this encoder")
            mods.append(nn.LeakyReLU(NEG_SLOPE))
            ch = out_ch
        mods.append(nn.Flatten())
        self.encoder = nn.Sequential(*mods)
        self.feature_shape = (ch, h, w)
        self.vis_proj = nn.Linear(ch * h * w, hidden)
        self.obs_proj = nn.Linear(OBS_DIM, hidden)
        self.gru = nn.GRUCell(hidden, hidden)
        self.head = nn.Linear(hidden, ACTION_DIM)
        with torch.no_grad():
            self.head.weight.mul_(0.01)
        # He init for the encoder: PyTorch's default conv init shrinks activations ~0.6x per layer, so through
        # six layers a sphere 1.5 m away changed the GRU input by ~1% and training learnt to ignore the image
        # (it hovered by wandering about, whatever it saw). With variance-preserving init it changes it by ~10%.
        for m in self.encoder.modules():
            if isinstance(m, (nn.Conv2d, SphereConv2d)):
                nn.init.kaiming_normal_(m.weight, a=NEG_SLOPE, nonlinearity="leaky_relu")
                if m.bias is not None:
                    nn.init.zeros_(m.bias)

    @property
    def input_pool(self) -> int:
        return self.pool.kernel_size if isinstance(self.pool, BlockMax) else 1

    def state_shapes(self) -> tuple[tuple[int, ...], ...]:
        if not self.motion_lag:
            return ((self.hidden,),)
        _, h, w = self.input_shape
        return ((self.hidden,), (self.motion_lag, self.spec.channels, h, w), (1,))

    def step(self, depth: Tensor, obs: Tensor, state: State) -> tuple[Tensor, State]:
        x, history = motion_input(self.pool(depth), state[1:], self.motion_lag)
        z = F.leaky_relu(self.vis_proj(self.encoder(x)) + self.obs_proj(obs), NEG_SLOPE)
        h = self.gru(z, state[0])
        return self.head(F.leaky_relu(h, NEG_SLOPE)), (h, *history)


def _out(n: int, k: int, s: int, padding: Padding) -> int:
    p = (k - 1) // 2 if padding != "none" else 0
    return (n + 2 * p - k) // s + 1
