"""SphereConv2d: tangent-plane geometry, equator = ordinary stencil, longitude equivariance, poles, gradients."""

import math

import pytest
import torch
import torch.nn.functional as F

from fly360.cameras import erp_lat_lon
from fly360.errors import Fly360Error
from fly360.spherical import SphereConv2d, tap_coordinates


def _pixel_to_latlon(row, col, h, w):
    """ERP convention (design section 2) for continuous pixel-index coordinates (centre of pixel i at i)."""
    return math.pi / 2 - math.pi * (row + 0.5) / h, math.pi - 2 * math.pi * (col + 0.5) / w


@pytest.mark.parametrize("stride", [1, 2])
def test_equator_taps_are_the_ordinary_stencil(stride):
    h, w = 64, 128
    row, col = tap_coordinates(h, w, 3, stride)
    ho, wo = h // stride, w // stride
    offs = torch.arange(3, dtype=torch.float64) - 1
    for io in (ho // 2 - 1, ho // 2):  # the two output rows next to the equator
        centre_r = stride * (io + 0.5) - 0.5
        centre_c = stride * (torch.arange(wo, dtype=torch.float64) + 0.5) - 0.5
        want_r = centre_r + offs[:, None].expand(3, 3)
        want_c = centre_c[:, None, None] + offs[None, :].expand(3, 3)
        assert torch.allclose(row[io], want_r.expand(wo, 3, 3), atol=5e-3)
        assert torch.allclose(col[io], want_c, atol=5e-3)


def test_taps_lie_on_the_tangent_plane_grid_everywhere():
    """Independent check of the inverse gnomonic: project every tap forward onto its centre's tangent plane."""
    h, w, k, s = 16, 32, 3, 2
    row, col = tap_coordinates(h, w, k, s)
    lat, lon = _pixel_to_latlon(row, col, h, w)
    ho, wo = h // s, w // s
    lat0, lon0 = _pixel_to_latlon(
        s * (torch.arange(ho, dtype=torch.float64) + 0.5) - 0.5,
        s * (torch.arange(wo, dtype=torch.float64) + 0.5) - 0.5,
        h,
        w,
    )
    lat0, lon0 = lat0[:, None, None, None], lon0[None, :, None, None]
    cos_c = torch.sin(lat0) * torch.sin(lat) + torch.cos(lat0) * torch.cos(lat) * torch.cos(lon - lon0)
    x = torch.cos(lat) * torch.sin(lon - lon0) / cos_c  # east
    y = (torch.cos(lat0) * torch.sin(lat) - torch.sin(lat0) * torch.cos(lat) * torch.cos(lon - lon0)) / cos_c  # north
    n = torch.arange(k, dtype=torch.float64) - 1
    want_x = (-n * math.tan(2 * math.pi / w))[None, :].expand(k, k)
    want_y = (-n * math.tan(math.pi / h))[:, None].expand(k, k)
    assert torch.allclose(x, want_x.expand_as(x), atol=1e-9)
    assert torch.allclose(y, want_y.expand_as(y), atol=1e-9)
    assert (row >= -0.5 - 1e-9).all() and (row <= h - 0.5 + 1e-9).all()


def test_taps_stay_local_near_the_equator():
    """The official release's reshape bug mixed strips 120 degrees apart; every tap here is within 1.5 px."""
    h, w = 64, 128
    for stride in (1, 2):
        row, col = tap_coordinates(h, w, 3, stride)
        ho = h // stride
        lat0 = math.pi / 2 - math.pi * (torch.arange(ho) + 0.5) / ho
        band = lat0.abs() < math.radians(30)
        cr = row[band].mean(dim=(-2, -1), keepdim=True)
        cc = col[band].mean(dim=(-2, -1), keepdim=True)
        assert (row[band] - cr).abs().max() <= 1.5 and (col[band] - cc).abs().max() <= 1.5


def _circular_conv(x, weight, bias):
    return F.conv2d(F.pad(x, (1, 1, 1, 1), mode="circular"), weight, bias)


def test_equator_rows_match_nn_conv2d():
    torch.manual_seed(0)
    h, w = 64, 128
    sc = SphereConv2d(3, 5, 3, 1, height=h, width=w)
    x = torch.randn(2, 3, h, w)
    got = sc(x)[:, :, h // 2 - 1 : h // 2 + 1]
    ref = _circular_conv(x, sc.weight, sc.bias)[:, :, h // 2 - 1 : h // 2 + 1]
    # taps are off the integer stencil by < 5e-3 px (test above), so outputs differ by < that * sum|w| * 2 max|x|
    bound = 5e-3 * sc.weight.abs().sum(dim=(1, 2, 3)).max() * 2 * x.abs().max()
    assert (got - ref).abs().max() < bound
    assert (got - ref).abs().max() < 0.05 * ref.abs().max()


@pytest.mark.parametrize("grad", [True, False])  # gather path (autograd) and the CSR inference path
def test_rolling_input_by_k_stride_columns_rolls_output_by_k(grad):
    torch.manual_seed(1)
    h, w, s = 16, 32, 2
    sc = SphereConv2d(3, 4, 3, s, height=h, width=w)
    x = torch.randn(2, 3, h, w)
    with torch.set_grad_enabled(grad):
        for k in (1, 3, 5):
            a = sc(torch.roll(x, k * s, dims=-1))
            b = torch.roll(sc(x), k, dims=-1)
            assert torch.allclose(a, b, atol=1e-5)


def test_longitude_constant_input_gives_longitude_constant_output():
    torch.manual_seed(2)
    h, w = 32, 64
    sc = SphereConv2d(2, 3, 3, 2, height=h, width=w)
    x = torch.randn(1, 2, h, 1).expand(1, 2, h, w).contiguous()
    y = sc(x)
    assert (y - y[..., :1]).abs().max() < 1e-5  # no seam at the image border, none anywhere


def test_constant_input_gives_constant_output_including_poles():
    sc = SphereConv2d(1, 2, 3, 2, height=16, width=32)
    y = sc(torch.full((1, 1, 16, 32), 0.7))
    want = 0.7 * sc.weight.sum(dim=(1, 2, 3)) + sc.bias
    assert torch.allclose(y, want.view(1, 2, 1, 1).expand_as(y), atol=1e-5)


@pytest.mark.parametrize("stride", [1, 2])
def test_samples_are_a_smooth_function_of_direction_across_the_pole(stride):
    """Sample f(dir) = x + 0.5 y: each tap must read f at the tap's own direction (reflection over the pole)."""
    h, w = 32, 64
    sc = SphereConv2d(1, 1, 3, stride, height=h, width=w)
    i = torch.arange(h, dtype=torch.float64)[:, None]
    j = torch.arange(w, dtype=torch.float64)[None, :]

    def f(lat, lon):
        return torch.cos(lat) * torch.cos(lon) + 0.5 * torch.cos(lat) * torch.sin(lon)

    img = f(*_pixel_to_latlon(i, j, h, w)).float()[None, None]
    ho, wo = h // stride, w // stride
    taps = sc.sample(img)[0, 0].reshape(ho, 3, wo, 3).permute(0, 2, 1, 3).double()
    row, col = tap_coordinates(h, w, 3, stride)
    want = f(*_pixel_to_latlon(row, col, h, w))
    # bilinear interpolation of this smooth function: error below (pixel angle)^2 / 2 ~ 0.005
    assert (taps - want).abs().max() < 0.01
    beyond = row < 0  # taps that need the row mirrored over the pole
    if stride == 2:
        assert beyond.any()
    assert ((taps - want) * beyond).abs().max() < 0.01


def test_gradients_flow_to_input_and_weights():
    sc = SphereConv2d(2, 4, 3, 2, height=16, width=32)
    x = torch.randn(2, 2, 16, 32, requires_grad=True)
    sc(x).square().sum().backward()
    for g in (x.grad, sc.weight.grad, sc.bias.grad):
        assert g is not None and torch.isfinite(g).all() and g.abs().sum() > 0
    assert (x.grad.abs().sum(dim=(0, 1)) > 0).all()  # every input pixel reaches the output


@pytest.mark.parametrize("batch, stride", [(4, 2), (1, 2), (3, 1)])
def test_sparse_path_equals_gather_path_in_value_and_gradients(batch, stride):
    torch.manual_seed(3)
    sc = SphereConv2d(3, 6, 3, stride, height=16, width=32)
    x = torch.randn(batch, 3, 16, 32, requires_grad=True)
    upstream = torch.randn(batch, 6, 16 // stride, 32 // stride)
    grads = []
    for forward in (sc._forward_gather, sc._forward_sparse):
        y = forward(x)
        assert y.is_contiguous()  # NCHW from both: a channels-last output makes the next conv reorder its weights
        (y * upstream).sum().backward()
        grads.append((y.detach(), x.grad, sc.weight.grad, sc.bias.grad))
        x.grad = sc.weight.grad = sc.bias.grad = None
    for ref, fast in zip(*grads, strict=True):  # float32 sums in another order: relative to the largest value
        assert torch.allclose(ref, fast, rtol=1e-5, atol=1e-5 * float(ref.abs().max()))
    with torch.inference_mode():
        assert torch.allclose(sc(x), grads[0][0], atol=1e-5)


def test_cpu_float32_uses_the_sparse_path_and_the_rest_the_gather_path():
    sc = SphereConv2d(1, 2, 3, 2, height=16, width=32)
    for b in (1, 2, 3, 4, 5, 2):
        sc(torch.randn(b, 1, 16, 32, requires_grad=True))
    assert list(sc._csr_by_batch) == [2, 3, 4, 5]  # training on CPU takes the CSR product; last 4 sizes kept
    sc64 = SphereConv2d(1, 2, 3, 2, height=16, width=32).double()
    sc64(torch.randn(1, 1, 16, 32, dtype=torch.float64))
    assert not sc64._csr_by_batch


def test_bad_input_is_refused():
    sc = SphereConv2d(1, 2, 3, 2, height=16, width=32)
    with pytest.raises(Fly360Error, match="expects"):
        sc(torch.zeros(1, 1, 16, 30))
    with pytest.raises(Fly360Error, match="divisible"):
        SphereConv2d(1, 2, 3, 2, height=15, width=32)


def test_output_grid_is_the_erp_grid_of_fly360_cameras():
    """The centre tap of output pixel (i, j) looks where ``erp_lat_lon`` says ERP pixel (i, j) of the output looks."""
    h, w, s = 32, 64, 2
    row, col = tap_coordinates(h, w, 3, s)
    lat, lon = _pixel_to_latlon(row[..., 1, 1], col[..., 1, 1], h, w)
    lat_ref, lon_ref = erp_lat_lon(h // s, w // s)
    assert torch.allclose(lat, lat_ref, atol=1e-12) and torch.allclose(lon, lon_ref, atol=1e-12)
