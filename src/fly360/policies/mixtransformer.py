"""MixTransformer (SegFormer-style) encoder and the ViT forward-view baselines (ViT+LSTM, ViT+FC).

Paper table "transformer-based forward-view baseline": two MiT stages on a 60x90 depth image
(1->32: patch 7, stride 4, heads 1; 32->64: patch 3, stride 2, heads 2; 2 blocks each), feature alignment
(PixelShuffle x2 on stage 2, bilinear upsampling of stage 1 to 16x24, concat 48 channels), Conv 48->12,
flatten (4608) -> Linear 512, concat with the observation, then a 3-layer LSTM (128) or an MLP head.
Spatial-reduction ratios 8 and 4 and the Mix-FFN expansion 8 follow the baseline's public configuration.
The latent is concatenated with our 10-D observation (522 inputs; the original used ``[512, o/10, q]`` = 517
with its own 1-D command and a quaternion; our observation already carries the up vector).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from fly360.policies.base import ACTION_DIM, OBS_DIM, InputSpec, Policy, State

NEG_SLOPE = 0.05


class EfficientSelfAttention(nn.Module):
    """Multi-head self-attention whose keys/values come from a map shrunk by a strided conv (ratio ``sr``)."""

    def __init__(self, dim: int, heads: int, sr: int) -> None:
        super().__init__()
        self.heads, self.sr = heads, sr
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.proj = nn.Linear(dim, dim)
        if sr > 1:
            self.reduce = nn.Conv2d(dim, dim, sr, sr)
            self.norm = nn.LayerNorm(dim)

    def forward(self, x: Tensor, h: int, w: int) -> Tensor:
        b, n, c = x.shape
        d = c // self.heads
        q = self.q(x).reshape(b, n, self.heads, d).transpose(1, 2)
        kv_src = x
        if self.sr > 1 and h >= self.sr and w >= self.sr:
            kv_src = self.norm(self.reduce(x.transpose(1, 2).reshape(b, c, h, w)).flatten(2).transpose(1, 2))
        kv = self.kv(kv_src).reshape(b, -1, 2, self.heads, d).permute(2, 0, 3, 1, 4)
        attn = torch.softmax(q @ kv[0].transpose(-2, -1) * (1.0 / math.sqrt(d)), dim=-1)
        return self.proj((attn @ kv[1]).transpose(1, 2).reshape(b, n, c))


class MixFFN(nn.Module):
    """Linear -> 3x3 depthwise conv (positional information, no position embedding) -> GELU -> Linear."""

    def __init__(self, dim: int, expansion: int) -> None:
        super().__init__()
        hid = dim * expansion
        self.fc1 = nn.Linear(dim, hid)
        self.dw = nn.Conv2d(hid, hid, 3, padding=1, groups=hid)
        self.fc2 = nn.Linear(hid, dim)

    def forward(self, x: Tensor, h: int, w: int) -> Tensor:
        b, n, _ = x.shape
        y = self.fc1(x)
        y = self.dw(y.transpose(1, 2).reshape(b, -1, h, w)).flatten(2).transpose(1, 2)
        return self.fc2(F.gelu(y))


class MiTBlock(nn.Module):
    def __init__(self, dim: int, heads: int, sr: int, expansion: int) -> None:
        super().__init__()
        self.norm1, self.norm2 = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.attn = EfficientSelfAttention(dim, heads, sr)
        self.ffn = MixFFN(dim, expansion)

    def forward(self, x: Tensor, h: int, w: int) -> Tensor:
        x = x + self.attn(self.norm1(x), h, w)
        return x + self.ffn(self.norm2(x), h, w)


class MiTStage(nn.Module):
    """Overlapping patch embedding (strided conv, kernel > stride) + LayerNorm, blocks, LayerNorm."""

    def __init__(
        self, in_ch: int, dim: int, patch: int, stride: int, heads: int, layers: int, sr: int, expansion: int
    ) -> None:
        super().__init__()
        self.embed = nn.Conv2d(in_ch, dim, patch, stride, padding=patch // 2)
        self.embed_norm = nn.LayerNorm(dim)
        self.blocks = nn.ModuleList(MiTBlock(dim, heads, sr, expansion) for _ in range(layers))
        self.norm = nn.LayerNorm(dim)

    def forward(self, x: Tensor) -> Tensor:
        x = self.embed(x)
        b, c, h, w = x.shape
        t = self.embed_norm(x.flatten(2).transpose(1, 2))
        for blk in self.blocks:
            t = blk(t, h, w)
        return self.norm(t).transpose(1, 2).reshape(b, c, h, w)


class ViTPolicy(Policy):
    """The two-stage MiT encoder with either a 3-layer LSTM controller (``head="lstm"``) or an MLP head."""

    def __init__(self, spec: InputSpec, head: str = "lstm", lstm_layers: int = 3, hidden: int = 128) -> None:
        super().__init__()
        self.spec, self.head_kind, self.lstm_layers, self.hidden = spec, head, lstm_layers, hidden
        self.stage1 = MiTStage(spec.channels, 32, patch=7, stride=4, heads=1, layers=2, sr=8, expansion=8)
        self.stage2 = MiTStage(32, 64, patch=3, stride=2, heads=2, layers=2, sr=4, expansion=8)
        with torch.no_grad():
            f1 = self.stage1(torch.zeros(1, *spec.depth_shape))
            f2 = self.stage2(f1)
        self.align_size = (2 * f2.shape[2], 2 * f2.shape[3])  # 16x24 for 60x90 input
        self.shuffle = nn.PixelShuffle(2)
        self.down = nn.Conv2d(32 + 64 // 4, 12, 3, padding=1)
        self.vis_proj = nn.Linear(12 * self.align_size[0] * self.align_size[1], 512)
        latent = 512 + OBS_DIM
        if head == "lstm":
            self.state_names = ("h", "c")
            self.lstm = nn.LSTM(latent, hidden, num_layers=lstm_layers, dropout=0.1, batch_first=True)
            self.out = nn.Linear(hidden, ACTION_DIM)
        else:
            self.mlp = nn.Linear(latent, 256)
            self.out = nn.Linear(256, ACTION_DIM)
        with torch.no_grad():
            self.out.weight.mul_(0.01)

    def state_shapes(self) -> tuple[tuple[int, ...], ...]:
        return ((self.lstm_layers, self.hidden), (self.lstm_layers, self.hidden)) if self.head_kind == "lstm" else ()

    def encode(self, depth: Tensor) -> Tensor:
        f1 = self.stage1(depth)
        f2 = self.stage2(f1)
        up = F.interpolate(f1, size=self.align_size, mode="bilinear", align_corners=True)
        x = self.down(torch.cat([up, self.shuffle(f2)], 1))
        return self.vis_proj(x.flatten(1))

    def step(self, depth: Tensor, obs: Tensor, state: State) -> tuple[Tensor, State]:
        z = torch.cat([self.encode(depth), obs], 1)
        if self.head_kind != "lstm":
            return self.out(F.leaky_relu(self.mlp(z), NEG_SLOPE)), ()
        h0, c0 = (s.transpose(0, 1).contiguous() for s in state)  # batch-first state -> (layers, B, H)
        y, (h, c) = self.lstm(z[:, None], (h0, c0))
        return self.out(y[:, 0]), (h.transpose(0, 1), c.transpose(0, 1))
