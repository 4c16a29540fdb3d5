"""Spherical layers on equirectangular (ERP) feature maps: :class:`SphereConv2d` and :class:`SphericalPad`.

Both the policies (``fly360.policies``) and the panoramic depth network (``fly360.perception.panodepth``) build
on them, so they live outside either package.

:class:`SphereConv2d`: for every output pixel (an ERP pixel centre of the ``H/stride x W/stride`` output
grid), the ``k x k`` taps are laid out on the tangent plane at that point with the input's angular pixel
spacing (``tan`` of it, so axis-aligned taps sit exactly one pixel angle away), mapped back to the sphere by
the inverse gnomonic projection, and sampled bilinearly from the input. Longitude wraps; a tap that falls past
a pole is read from the pixel reflected over the pole (row mirrored, longitude shifted by pi). Each tap window
is then an ordinary ``k x k`` patch, so the layer is ``gather -> conv(k, stride=k)`` with a standard
``(out, in, k, k)`` weight: ``weight[:, :, a, b]`` multiplies the tap ``a - (k-1)/2`` rows down and
``b - (k-1)/2`` columns right of the centre, exactly as in ``nn.Conv2d``.

The sampling is a fixed sparse linear map, precomputed once as 4 gather indices and 4 bilinear weights per
tap (buffers). GPUs and ONNX export use it as Gather/Mul/Add (no grid_sample, any opset >= 11); float32 on
CPU, training included, uses the same table as one CSR matrix product followed by a single GEMM: about 3x
faster at batch 1, and the ``quick`` training network's forward and backward step 1.14-1.16x faster at batch 16
(``benchmarks/train_step.py``). The tests check that both paths agree, gradients included.

Unlike the official release (whose grid was reshaped without a permute, so windows mixed strips 120 degrees
apart), the windows here are laid out ``(row, tap_row, col, tap_col)`` so each window is local.
"""

from __future__ import annotations

import math
import warnings

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from fly360.errors import Fly360Error


def tap_coordinates(height: int, width: int, kernel_size: int = 3, stride: int = 1) -> tuple[Tensor, Tensor]:
    """Continuous input pixel coordinates of every tap, ``(row, col)`` each ``(H_out, W_out, k, k)`` float64.

    Pixel-index units: input pixel ``(i, j)`` has its centre at ``(i, j)``. Columns are not wrapped (they
    may leave ``[0, W)``); rows stay in ``[-0.5, H - 0.5]`` because latitude cannot pass a pole.
    """
    _check_geometry(height, width, kernel_size, stride)
    ho, wo = height // stride, width // stride
    half = (kernel_size - 1) / 2
    offs = torch.arange(kernel_size, dtype=torch.float64) - half
    m = offs[:, None].expand(kernel_size, kernel_size)  # row offset (down)
    n = offs[None, :].expand(kernel_size, kernel_size)  # column offset (right)
    # tangent plane: x east (increasing longitude = decreasing column), y north (decreasing row)
    x = -n * math.tan(2 * math.pi / width)
    y = -m * math.tan(math.pi / height)
    lat0 = (math.pi / 2 - math.pi * (torch.arange(ho, dtype=torch.float64) + 0.5) / ho)[:, None, None]
    rho = torch.hypot(x, y)
    c = torch.atan(rho)
    sin_c, cos_c = torch.sin(c), torch.cos(c)
    safe_rho = torch.where(rho > 0, rho, torch.ones_like(rho))
    sin_lat = cos_c * torch.sin(lat0) + torch.where(rho > 0, y * sin_c / safe_rho, 0.0) * torch.cos(lat0)
    lat = torch.asin(sin_lat.clamp(-1.0, 1.0))
    dlon = torch.atan2(x * sin_c, rho * torch.cos(lat0) * cos_c - y * torch.sin(lat0) * sin_c)  # (Ho, k, k)
    row = (math.pi / 2 - lat) / math.pi * height - 0.5
    # column of the centre is exact in binary; offsets depend only on the output row -> exact roll equivariance
    col_centre = stride * (torch.arange(wo, dtype=torch.float64) + 0.5) - 0.5
    col = col_centre[None, :, None, None] - (dlon / (2 * math.pi) * width)[:, None]
    return row[:, None].expand(ho, wo, kernel_size, kernel_size), col


def sampling_table(height: int, width: int, kernel_size: int = 3, stride: int = 1) -> tuple[Tensor, Tensor]:
    """Bilinear gather table: flat input indices ``(4, N)`` int64 and weights ``(4, N)`` float64.

    ``N = H_out * k * W_out * k`` in the order of the ``(H_out k) x (W_out k)`` tap image.
    """
    row, col = tap_coordinates(height, width, kernel_size, stride)
    row = row.permute(0, 2, 1, 3).reshape(-1)  # (Ho, k, Wo, k): window-local layout
    col = col.permute(0, 2, 1, 3).reshape(-1)
    r0, c0 = torch.floor(row), torch.floor(col)
    fr, fc = row - r0, col - c0
    idx, wts = [], []
    for dr, dc, w in ((0, 0, (1 - fr) * (1 - fc)), (0, 1, (1 - fr) * fc), (1, 0, fr * (1 - fc)), (1, 1, fr * fc)):
        r, c = (r0 + dr).long(), (c0 + dc).long()
        over = (r < 0) | (r >= height)  # reflect over the pole: mirror the row, turn half way round
        r = torch.where(r < 0, -1 - r, torch.where(r >= height, 2 * height - 1 - r, r))
        c = torch.where(over, c + width // 2, c).remainder(width)
        idx.append(r * width + c)
        wts.append(w)
    return torch.stack(idx), torch.stack(wts)


def _check_geometry(height: int, width: int, kernel_size: int, stride: int) -> None:
    if kernel_size < 1 or stride < 1:
        raise Fly360Error(f"SphereConv2d: kernel_size and stride must be >= 1, got {kernel_size}, {stride}")
    if height % stride or width % stride or width % 2:
        raise Fly360Error(
            f"SphereConv2d: ERP input {height}x{width} must be divisible by the stride {stride} and have an even width"
        )


def _use_sparse(x: Tensor) -> bool:
    """The CSR path serves float32 on CPU, training included (autograd differentiates the CSR product with
    respect to the dense input); GPUs, other dtypes and export (tracing) use the gather path."""
    tracing = torch.jit.is_tracing() or torch.onnx.is_in_onnx_export() or torch.compiler.is_compiling()
    return x.device.type == "cpu" and not tracing and x.dtype == torch.float32


def _csr_matrix(index: Tensor, weights: Tensor, n_in: int, out_size: tuple[int, int], k: int) -> Tensor:
    """The sampling table as a sparse ``(Ho Wo k k, H W)`` matrix, rows in (out row, out col, tap row, tap col)."""
    ho, wo = out_size
    n = index.shape[1]
    # table columns are laid out (ho, ka, wo, kb); row r of the matrix takes table column perm[r]
    perm = torch.arange(n).reshape(ho, k, wo, k).permute(0, 2, 1, 3).reshape(-1)
    pos = torch.empty_like(perm)
    pos[perm] = torch.arange(n)
    rows = pos.repeat(4)
    ij = torch.stack([rows, index.cpu().reshape(-1)])
    coo = torch.sparse_coo_tensor(ij, weights.cpu().reshape(-1), (n, n_in), check_invariants=True).coalesce()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "sparse CSR support is in beta"
        return coo.to_sparse_csr()


_CSR_BATCH_SIZES_KEPT = 4


def _int32_csr(m: Tensor) -> Tensor:
    return torch.sparse_csr_tensor(
        m.crow_indices().int(), m.col_indices().int(), m.values(), m.shape, check_invariants=False
    )


def _block_diagonal(single: Tensor, batch: int) -> tuple[Tensor, Tensor]:
    """``batch`` copies of the CSR matrix ``single`` along the diagonal, and the transpose of that, both CSR."""
    crow, col, val = single.crow_indices(), single.col_indices(), single.values()
    (rows, cols), nnz = single.shape, val.numel()
    k = torch.arange(batch)
    crow_b = torch.cat([(crow[:-1][None] + k[:, None] * nnz).reshape(-1), torch.tensor([batch * nnz])])
    col_b = (col[None] + k[:, None] * cols).reshape(-1)
    shape = (batch * rows, batch * cols)
    matrix = torch.sparse_csr_tensor(crow_b, col_b, val.repeat(batch), shape, check_invariants=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "sparse CSR support is in beta"
        transposed = matrix.t().to_sparse_csr()
    return _int32_csr(matrix), _int32_csr(transposed)


class _CsrProduct(torch.autograd.Function):
    """``matrix @ dense`` for a constant CSR ``matrix``, whose backward uses the given transpose instead of
    transposing the matrix again on every call (what autograd does for ``torch.sparse.mm``)."""

    @staticmethod
    def forward(ctx, dense: Tensor, matrix: Tensor, transposed: Tensor) -> Tensor:
        ctx.transposed = transposed
        return torch.sparse.mm(matrix, dense)

    @staticmethod
    def backward(ctx, grad: Tensor) -> tuple[Tensor, None, None]:
        return torch.sparse.mm(ctx.transposed, grad.contiguous()), None, None


class SphereConv2d(nn.Module):
    """Spherical ``k x k`` convolution on ERP feature maps ``(B, C, H, W) -> (B, out_ch, H/stride, W/stride)``.

    The input size must be given (``height``, ``width``) because the sampling table depends on it.
    """

    def __init__(
        self,
        in_ch: int,
        out_ch: int,
        kernel_size: int = 3,
        stride: int = 1,
        *,
        height: int = 64,
        width: int = 128,
        bias: bool = True,
    ) -> None:
        super().__init__()
        self.in_ch, self.out_ch, self.kernel_size, self.stride = in_ch, out_ch, kernel_size, stride
        self.height, self.width = height, width
        idx, wts = sampling_table(height, width, kernel_size, stride)
        self.register_buffer("index", idx, persistent=False)
        self.register_buffer("weights", wts.float(), persistent=False)
        conv = nn.Conv2d(in_ch, out_ch, kernel_size, bias=bias)  # default init as for nn.Conv2d
        self.weight = conv.weight
        self.bias = conv.bias
        self._csr_by_batch: dict[int, tuple[Tensor, Tensor]] = {}  # built on the first float32 CPU calls

    @property
    def out_size(self) -> tuple[int, int]:
        return self.height // self.stride, self.width // self.stride

    def _check(self, x: Tensor) -> None:
        if x.dim() != 4 or tuple(x.shape[1:]) != (self.in_ch, self.height, self.width):
            raise Fly360Error(
                f"SphereConv2d expects (B, {self.in_ch}, {self.height}, {self.width}), got {tuple(x.shape)}"
            )

    def sample(self, x: Tensor) -> Tensor:
        """The tap image ``(B, C, H_out k, W_out k)``: every k x k block is one output pixel's window."""
        self._check(x)
        b, ch = x.shape[0], x.shape[1]
        flat = x.reshape(b * ch, self.height * self.width)
        w = self.weights.to(x.dtype)
        out = flat.index_select(1, self.index[0]) * w[0]
        for t in range(1, 4):
            out = out + flat.index_select(1, self.index[t]) * w[t]
        ho, wo = self.out_size
        return out.reshape(b, ch, ho * self.kernel_size, wo * self.kernel_size)

    def forward(self, x: Tensor) -> Tensor:
        return self._forward_sparse(x) if _use_sparse(x) else self._forward_gather(x)

    def _forward_gather(self, x: Tensor) -> Tensor:
        return F.conv2d(self.sample(x), self.weight, self.bias, stride=self.kernel_size)

    def _forward_sparse(self, x: Tensor) -> Tensor:
        """CPU fast path: the same sampling as one CSR matrix product, then one GEMM.

        The matrix is block-diagonal over the batch (:meth:`_batch_csr`) and multiplies the channels-last input
        ``(B H W, C)``. Its rows are ordered (sample, out row, out col, tap row, tap col), so the product is
        already the GEMM's ``(B Ho Wo, k k C)`` operand: no reordering of the k*k times larger tap tensor. Those
        copies, and the sparse transpose autograd made in every backward pass, were 15-19% of the forward and
        backward time of the ``quick`` network's two SphereConv layers at batch 16.
        """
        self._check(x)
        b, ch = x.shape[0], x.shape[1]
        ho, wo = self.out_size
        kk = self.kernel_size**2
        matrix, transposed = self._batch_csr(b)
        pixels = x.permute(0, 2, 3, 1).reshape(b * self.height * self.width, ch)  # a view for one channel
        taps = _CsrProduct.apply(pixels, matrix, transposed).view(b * ho * wo, kk * ch)  # float32 (_use_sparse)
        w = self.weight.permute(0, 2, 3, 1).reshape(self.out_ch, kk * ch)
        y = taps @ w.t() if self.bias is None else torch.addmm(self.bias, taps, w.t())
        # NCHW, as the gather path returns: a channels-last view here makes every planar conv after it reorder its
        # weights on each call (once forward, twice backward), about 5% of a quick training iteration
        return y.reshape(b, ho, wo, self.out_ch).permute(0, 3, 1, 2).contiguous()

    def _batch_csr(self, batch: int) -> tuple[Tensor, Tensor]:
        """The sampling matrix repeated ``batch`` times along the diagonal, and its transpose (for backward), with
        int32 indices (MKL's kernels would convert int64 ones on every call). Kept for the last few batch sizes:
        the ``paper`` network's first layer at batch 32 holds 2.4M entries each way (about 20 MB)."""
        if batch not in self._csr_by_batch:
            if len(self._csr_by_batch) >= _CSR_BATCH_SIZES_KEPT:
                self._csr_by_batch.pop(next(iter(self._csr_by_batch)))
            single = _csr_matrix(self.index, self.weights, self.height * self.width, self.out_size, self.kernel_size)
            self._csr_by_batch[batch] = _block_diagonal(single, batch)
        return self._csr_by_batch[batch]

    def extra_repr(self) -> str:
        return (
            f"{self.in_ch}, {self.out_ch}, kernel_size={self.kernel_size}, stride={self.stride}, "
            f"input={self.height}x{self.width}"
        )


class SphericalPad(nn.Module):
    """Pad an ERP feature map by ``p``: circular in longitude, reflected over the pole in latitude.

    The row above row 0 is row 0 seen from the other side of the pole (longitude + pi), so a planar conv on
    an ERP map sees the true neighbours at the seam and at the poles.
    """

    def __init__(self, p: int) -> None:
        super().__init__()
        self.p = p

    def forward(self, x: Tensor) -> Tensor:
        p, w = self.p, x.shape[-1]
        top = torch.roll(x[..., :p, :].flip(-2), w // 2, -1)
        bottom = torch.roll(x[..., -p:, :].flip(-2), w // 2, -1)
        x = torch.cat([top, x, bottom], -2)
        return torch.cat([x[..., -p:], x, x[..., :p]], -1)
