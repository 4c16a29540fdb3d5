"""Deployment-only fast path for the conv-GRU policies: ``optimize_for_inference(policy) -> InferencePolicy``.

The result has the same ``forward(depth, obs, state) -> (action, new_state)`` contract, input checks and
state API as the source policy, and is a snapshot of its weights (re-run after changing them); training,
checkpoints and export are untouched. What it changes, measured in ``docs/performance.md`` (Policy networks):

* The encoder runs in NHWC (channels-last) layout from end to end, so no layer permutes its input.
* SphereConv is :class:`~fly360.spherical.SphereConv2d`'s own bilinear sampling table, applied as
  ``embedding_bag`` (or one CSR product for a single-channel input), then one GEMM with the LeakyReLU fused
  into it (oneDNN post-op).
* The spherical padding is one precomputed row gather (the index map of :class:`SphericalPad` itself).
* Planar convs are oneDNN convolutions with prepacked weights and the LeakyReLU fused.
* ``conv_dtype="bfloat16"`` runs the convolution GEMMs in bf16 (fp32 accumulation). That is about 2x faster
  on CPUs with AVX512-BF16 or AMX. The tap sampling, the first SphereConv's 9-long dot products, the
  observation projection, the GRU and the head stay fp32.
* ``proj_dtype`` stores the big visual projection (16384 -> 256 for ``fly360``, 16.8 MB in fp32, read at
  every batch-1 step) as fp16 (fbgemm, 8.4 MB), bf16 (oneDNN) or int8 (fbgemm dynamic quantisation, 4.2 MB).
  Its columns are permuted once so that it reads the NHWC feature map.

The accuracy cost (action vs the fp32 policy over a recurrent sequence) is checked in
``tests/test_policies_inference.py``.
"""

from __future__ import annotations

import copy
import functools
import warnings
from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from fly360.errors import Fly360Error
from fly360.policies.base import Policy, StandIn, State, block_max
from fly360.policies.convgru import NEG_SLOPE, ConvGRUPolicy, motion_input
from fly360.spherical import SphereConv2d, SphericalPad, _csr_matrix, _int32_csr

ConvDtype = Literal["float32", "bfloat16"]
ProjDtype = Literal["float32", "float16", "bfloat16", "int8"]
CONV_DTYPES = ("float32", "bfloat16")
PROJ_DTYPES = ("float32", "float16", "bfloat16", "int8")


def bf16_supported() -> bool:
    """Whether oneDNN has native bf16 kernels on this CPU (AVX512-BF16 / AMX); otherwise bf16 is emulated."""
    return bool(torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported())


def _act(relu: bool) -> tuple[str, list[float]]:
    return ("leaky_relu", [NEG_SLOPE]) if relu else ("none", [])


class _SphereStage(nn.Module):
    """SphereConv on NHWC: bilinear tap gather (fp32), then ``(B Ho Wo, k k C) @ (k k C, out)`` with fused act.

    The gather is :class:`SphereConv2d`'s own table, rows reordered to (out row, out col, tap row, tap col). It
    runs as ``embedding_bag`` (4 weighted rows per tap, fastest for C > 1), or as one CSR product (SpMV) when the
    table has a single column, where ``embedding_bag``'s per-bag overhead dominates.
    """

    def __init__(self, conv: SphereConv2d, relu: bool, dtype: torch.dtype) -> None:
        super().__init__()
        self.hw, self.out_size, self.kk, self.out_ch = (
            conv.height * conv.width,
            conv.out_size,
            conv.kernel_size**2,
            conv.out_ch,
        )
        ho, wo, k = *conv.out_size, conv.kernel_size
        order = torch.arange(conv.index.shape[1]).reshape(ho, k, wo, k).permute(0, 2, 1, 3).reshape(-1)
        index = conv.index[:, order].t().reshape(-1).int()  # 4 input rows per tap, flat, with bag offsets
        self.register_buffer("index", index, persistent=False)
        self.register_buffer("offsets", torch.arange(0, index.numel(), 4, dtype=torch.int32), persistent=False)
        self.register_buffer("taps_w", conv.weights[:, order].t().reshape(-1).float(), persistent=False)
        csr = _int32_csr(_csr_matrix(conv.index, conv.weights, self.hw, conv.out_size, conv.kernel_size))
        self.register_buffer("csr", csr, persistent=False)
        # a k*k*C_in-long dot product (9 for the first layer) gains nothing from bf16, and the cast costs more
        dtype = dtype if self.kk * conv.in_ch >= 64 else torch.float32
        w = conv.weight.detach().permute(0, 2, 3, 1).reshape(conv.out_ch, -1)  # (out, k k C): tap-major rows
        self.register_buffer("weight", w.to(dtype, copy=True).contiguous(), persistent=False)
        bias = conv.bias.detach() if conv.bias is not None else torch.zeros(conv.out_ch)
        self.register_buffer("bias", bias.to(dtype, copy=True), persistent=False)
        self.attr, self.scalars = _act(relu)
        self.fused = relu

    def forward(self, x: Tensor) -> Tensor:
        b, c = x.shape[0], x.shape[-1]
        flat = x.reshape(b, self.hw, c)
        flat = (flat[0] if b == 1 else flat.permute(1, 0, 2).reshape(self.hw, b * c)).float()
        if flat.shape[1] == 1:
            taps = torch.sparse.mm(self.csr, flat)  # (Ho Wo k k, B C); CSR kernels are fp32 only
        else:
            taps = F.embedding_bag(self.index, flat, self.offsets, mode="sum", per_sample_weights=self.taps_w)
        ho, wo = self.out_size
        if b > 1:
            taps = taps.reshape(ho * wo, self.kk, b, c).permute(2, 0, 1, 3)
        taps = taps.reshape(b * ho * wo, self.kk * c).to(self.weight.dtype)
        y = torch.ops.mkldnn._linear_pointwise(taps, self.weight, self.bias, self.attr, self.scalars, "")
        return y.view(b, ho, wo, self.out_ch)


class _PadStage(nn.Module):
    """:class:`SphericalPad` on NHWC as one gather; the indices are SphericalPad applied to an index map."""

    def __init__(self, pad: SphericalPad, height: int, width: int) -> None:
        super().__init__()
        index = pad(torch.arange(height * width).view(1, 1, height, width))[0, 0]
        self.out_hw, self.fused = tuple(index.shape), False
        self.register_buffer("index", index.reshape(-1), persistent=False)

    def forward(self, x: Tensor) -> Tensor:
        b, c = x.shape[0], x.shape[-1]
        return x.reshape(b, -1, c).index_select(1, self.index).view(b, *self.out_hw, c)


class _ConvStage(nn.Module):
    """Planar conv on NHWC: oneDNN convolution, prepacked weight, fused act (channels-last in and out).

    oneDNN picks the packed weight layout for one thread count and batch size; run with another, it re-orders
    the weight on every call (measured 5-10x slower). So the weight is packed on first use for each
    ``(torch threads, batch)`` pair it meets (batch 1 at build), and that packing is kept.
    """

    def __init__(self, conv: nn.Conv2d, relu: bool, dtype: torch.dtype, in_shape: tuple[int, int, int]) -> None:
        super().__init__()
        if conv.padding_mode != "zeros" or isinstance(conv.padding, str):
            raise Fly360Error(f"optimize_for_inference: unsupported conv padding {conv.padding!r}")
        self.args = (list(conv.padding), list(conv.stride), list(conv.dilation), conv.groups)
        self.in_shape = list(in_shape)
        self.register_buffer("weight", conv.weight.detach().to(dtype, copy=True), persistent=False)
        bias = conv.bias.detach() if conv.bias is not None else torch.zeros(conv.out_channels)
        self.register_buffer("bias", bias.to(dtype, copy=True), persistent=False)
        self.attr, self.scalars = _act(relu)
        self.fused = relu
        self.packed: dict[tuple[int, int], Tensor] = {}
        self.packed_weight(1)  # a runtime's batch of one at this thread count: its first decision packs nothing

    def packed_weight(self, batch: int) -> Tensor:
        """The weight packed for ``batch`` inputs at the current torch thread count (packed once per pair)."""
        key = (torch.get_num_threads(), batch)
        if key not in self.packed:
            shape = [batch, *self.in_shape]
            self.packed[key] = torch.ops.mkldnn._reorder_convolution_weight(self.weight, *self.args, shape)
        return self.packed[key]

    def forward(self, x: Tensor) -> Tensor:
        xc = x.permute(0, 3, 1, 2).to(self.weight.dtype)  # a channels-last view, no copy
        w = self.packed_weight(x.shape[0])
        y = torch.ops.mkldnn._convolution_pointwise(xc, w, self.bias, *self.args, self.attr, self.scalars, "")
        return y.permute(0, 2, 3, 1).contiguous()  # no-op: oneDNN keeps channels-last


@functools.cache
def bf16_packing_supported() -> bool:
    """Whether oneDNN can pack bf16 weights (convolution or linear) here: it needs AVX-512 (BW, VL, DQ) or
    AVX-NE-CONVERT, not native bf16 arithmetic, so an AVX-512 CPU without AVX512-BF16 has it (bf16 emulated)
    and an AVX2-only CPU does not."""
    if not torch.backends.mkldnn.is_available():
        return False
    try:
        torch.ops.mkldnn._reorder_linear_weight(torch.zeros(1, 1, dtype=torch.bfloat16), 1)
    except RuntimeError:
        return False
    return True


class _Projection(nn.Module):
    """``Linear`` whose weight is stored as fp32, fp16 (fbgemm), bf16 (oneDNN) or int8 (fbgemm, dynamic).

    int8: one symmetric scale per output row for the weight; the activation is quantised per call to 7 bits
    (``reduce_range``, so the u8 x s8 products cannot saturate on CPUs without VNNI), accumulation in int32.
    """

    def __init__(self, weight: Tensor, bias: Tensor, dtype: ProjDtype) -> None:
        super().__init__()
        self.dtype = dtype
        weight, bias = weight.detach().to(torch.float32, copy=True), bias.detach().to(torch.float32, copy=True)
        self.register_buffer("bias", bias, persistent=False)
        self.packed = None  # an opaque fbgemm object for fp16 / int8
        if dtype == "float16":
            self.packed = torch.ops.quantized.linear_prepack_fp16(weight, bias)
        elif dtype == "int8":
            scales = weight.abs().amax(1).clamp_min(1e-12).double() / 127
            zero = torch.zeros(weight.shape[0], dtype=torch.long)
            qweight = torch.quantize_per_channel(weight, scales, zero, 0, torch.qint8)
            self.packed = torch.ops.quantized.linear_prepack(qweight, bias)
        elif dtype == "bfloat16":
            weight = torch.ops.mkldnn._reorder_linear_weight(weight.bfloat16(), 1)
        self.register_buffer("weight", weight if dtype in ("float32", "bfloat16") else torch.empty(0), persistent=False)

    def forward(self, x: Tensor) -> Tensor:
        if self.dtype == "float32":
            return F.linear(x.float(), self.weight, self.bias)
        if self.dtype == "float16":
            return torch.ops.quantized.linear_dynamic_fp16(x.float(), self.packed)
        if self.dtype == "int8":
            return torch.ops.quantized.linear_dynamic(x.float(), self.packed, True)
        return torch.ops.mkldnn._linear_pointwise(x.bfloat16(), self.weight, None, "none", [], "").float() + self.bias


class InferencePolicy(StandIn):
    """A :class:`ConvGRUPolicy` rebuilt for CPU inference (see the module docstring); no autograd."""

    def __init__(self, source: ConvGRUPolicy, conv_dtype: ConvDtype, proj_dtype: ProjDtype) -> None:
        super().__init__(source)
        self.hidden, self.conv_dtype, self.proj_dtype = source.hidden, conv_dtype, proj_dtype
        dtype = getattr(torch, conv_dtype)
        self.motion_lag = source.motion_lag
        ch, h, w = source.input_shape
        stages: list[nn.Module] = []
        mods = list(source.encoder)
        for i, mod in enumerate(mods):
            relu = i + 1 < len(mods) and isinstance(mods[i + 1], nn.LeakyReLU)
            relu = relu and isinstance(mod, SphereConv2d | nn.Conv2d) and mods[i + 1].negative_slope == NEG_SLOPE
            if isinstance(mod, nn.Flatten) or (i > 0 and isinstance(mod, nn.LeakyReLU) and stages[-1].fused):
                continue  # implicit in the NHWC flatten / fused into the layer before
            if isinstance(mod, SphereConv2d):
                stages.append(_SphereStage(mod, relu, dtype))
                ch, (h, w) = mod.out_ch, mod.out_size
            elif isinstance(mod, SphericalPad):
                stages.append(_PadStage(mod, h, w))
                h, w = h + 2 * mod.p, w + 2 * mod.p
            elif isinstance(mod, nn.Conv2d):
                stages.append(_ConvStage(mod, relu, dtype, (ch, h, w)))
                ch = mod.out_channels
                h, w = (_conv_out(n, mod, d) for d, n in enumerate((h, w)))
            else:
                raise Fly360Error(f"optimize_for_inference: no fast path for encoder layer {type(mod).__name__}")
        if (ch, h, w) != tuple(source.feature_shape):
            raise Fly360Error(f"optimize_for_inference: traced feature map {(ch, h, w)} != {source.feature_shape}")
        self.stages = nn.Sequential(*stages)
        vis_w = source.vis_proj.weight.detach().view(-1, ch, h, w).permute(0, 2, 3, 1).reshape(source.hidden, -1)
        self.vis_proj = _Projection(vis_w, source.vis_proj.bias, proj_dtype)
        self.obs_proj = _frozen_copy(source.obs_proj)
        self.gru = _frozen_copy(source.gru)
        self.head = _frozen_copy(source.head)

    def encode(self, depth: Tensor, history: State = ()) -> tuple[Tensor, State]:
        """Encoder feature map, NHWC ``(B, H, W, C)`` in the conv dtype, and the updated frame history
        (``history``: the state after ``h``; for tests and profiling)."""
        x = depth.float()
        x = block_max(x, self.pool)
        x, history = motion_input(x, tuple(t.float() for t in history), self.motion_lag)
        return self.stages(x.permute(0, 2, 3, 1).contiguous()), history

    def step(self, depth: Tensor, obs: Tensor, state: State) -> tuple[Tensor, State]:
        with torch.no_grad():
            feat, history = self.encode(depth, state[1:])
            z = F.leaky_relu(self.vis_proj(feat.reshape(depth.shape[0], -1)) + self.obs_proj(obs.float()), NEG_SLOPE)
            h = self.gru(z, state[0].float())
            return self.head(F.leaky_relu(h, NEG_SLOPE)), (h, *history)


def optimize_for_inference(
    policy: Policy,
    conv_dtype: ConvDtype | None = None,
    proj_dtype: ProjDtype = "int8",
) -> InferencePolicy:
    """A fast CPU copy of ``policy`` (a conv-GRU network: ``fly360``, ``fly360-planar``, ``zhang2025-cnn``,
    ``cube6``, ``fisheye4``) for deployment and benchmarks; same ``forward(depth, obs, state)`` contract.

    ``conv_dtype`` defaults to ``"bfloat16"`` where the CPU has native bf16 kernels, else ``"float32"``;
    ``proj_dtype`` is the visual projection's weight storage. Both ``"float32"`` gives the fp32 result up to
    summation order. The GRU, the observation projection and the head always run in fp32 (small; measured no
    faster in fp16).
    """
    if not isinstance(policy, ConvGRUPolicy):
        raise Fly360Error(
            f"optimize_for_inference: only conv-GRU policies have a fast path, got {type(policy).__name__} "
            f"({policy.name or 'unnamed'})"
        )
    if conv_dtype is None:
        conv_dtype = "bfloat16" if bf16_supported() else "float32"
    if not torch.backends.mkldnn.is_available():
        raise Fly360Error("optimize_for_inference: this torch build has no oneDNN (mkldnn) support")
    for label, value, allowed, instead in (
        ("conv_dtype", conv_dtype, CONV_DTYPES, "'float32'"),
        ("proj_dtype", proj_dtype, PROJ_DTYPES, "'float16' or 'int8'"),
    ):
        if value not in allowed:
            raise Fly360Error(f"optimize_for_inference: {label} must be one of {', '.join(allowed)}, got {value!r}")
        if value == "bfloat16" and not bf16_packing_supported():
            raise Fly360Error(
                f"optimize_for_inference: {label} 'bfloat16' needs oneDNN's bf16 kernels (a CPU with AVX-512 "
                f"BW/VL/DQ or AVX-NE-CONVERT), which this CPU lacks; use {instead}"
            )
    if next(policy.parameters()).device.type != "cpu":
        raise Fly360Error("optimize_for_inference: the fast path is CPU-only; move the policy to the CPU first")
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "sparse CSR support is in beta"
        return InferencePolicy(policy, conv_dtype, proj_dtype).eval()


def _conv_out(n: int, conv: nn.Conv2d, d: int) -> int:
    return (n + 2 * conv.padding[d] - conv.dilation[d] * (conv.kernel_size[d] - 1) - 1) // conv.stride[d] + 1


def _frozen_copy(module: nn.Module) -> nn.Module:
    return copy.deepcopy(module).float().requires_grad_(False)


# --- accuracy check: the optimised policy's actions against the fp32 reference -----------------------------


def park_sequence(policy: Policy, steps: int = 16, seed: int = 0, speed: float = 3.0) -> tuple[Tensor, Tensor]:
    """Realistic inputs for ``policy``'s rig: encoded depth ``(T, 1, C, H, W)`` along a straight flight from a
    spawn point of ``generate("park", seed)`` (1/15 s steps), and matching observations ``(T, 1, 10)``."""
    from fly360.policies.base import encode_depth
    from fly360.render import render
    from fly360.scene.generators import generate
    from fly360.scene.primitives import SceneBatch

    scene = generate("park", seed, spawn_count=1)
    start = torch.tensor(scene.spawn_points[0], dtype=torch.float32)
    t = torch.arange(steps, dtype=torch.float32)[:, None]
    heading = torch.tensor([1.0, 0.0, 0.0])
    pos = start + speed / 15.0 * t * heading
    rot = torch.eye(3).expand(steps, 3, 3)
    scenes = SceneBatch.from_scenes([scene] * steps)
    depth = render(scenes, policy.spec.make_rig(), pos, rot, 24.0, backend="torch").depth
    gen = torch.Generator().manual_seed(seed)
    vel = speed * heading + 0.3 * torch.randn(steps, 3, generator=gen)
    obs = torch.cat(
        [
            (speed * heading).expand(steps, 3),
            vel,
            torch.tensor([0.0, 0.0, 1.0]).expand(steps, 3),
            torch.full((steps, 1), 0.3),
        ],
        1,
    )
    return encode_depth(depth)[:, None], obs[:, None]


@torch.no_grad()
def rescale_to_unit_activations(policy: ConvGRUPolicy, depth: Tensor, obs: Tensor, action_rms: float = 2.0) -> None:
    """Scale a random-init policy in place, layer by layer, so every conv output and the visual projection have
    unit RMS on ``depth`` (``(T, B, C, H, W)``), and the actions an RMS of ``action_rms`` m/s.

    Default init shrinks activations at every layer (and the head is scaled by 0.01), which would make any
    rounding error look negligible; trained networks have activations of order one.
    """
    history, steps = policy.initial_state(depth.shape[1])[1:], []
    for frame in policy.pool(depth.flatten(0, 1)).unflatten(0, depth.shape[:2]):
        x, history = motion_input(frame, history, policy.motion_lag)
        steps.append(x)
    x = torch.cat(steps)
    for mod in policy.encoder:
        x = mod(x)
        if isinstance(mod, SphereConv2d | nn.Conv2d):
            scale = x.pow(2).mean().sqrt().clamp_min(1e-12)
            mod.weight.div_(scale)
            mod.bias.div_(scale)
            x = x / scale
    scale = policy.vis_proj(x).pow(2).mean().sqrt()
    policy.vis_proj.weight.div_(scale)
    policy.vis_proj.bias.div_(scale)
    actions, _ = rollout(policy, depth, obs)
    gain = action_rms / actions.pow(2).mean().sqrt()
    policy.head.weight.mul_(gain)
    policy.head.bias.mul_(gain)


@torch.no_grad()
def rollout(policy: Policy, depth: Tensor, obs: Tensor) -> tuple[Tensor, Tensor]:
    """Run ``policy`` over a sequence (``depth (T, B, C, H, W)``, ``obs (T, B, 10)``) from a zero state; returns
    the actions ``(T, B, 6)`` and the final state's first tensor."""
    state = policy.initial_state(depth.shape[1])
    actions = []
    for d, o in zip(depth, obs, strict=True):
        a, state = policy(d, o, state)
        actions.append(a)
    return torch.stack(actions), state[0]
