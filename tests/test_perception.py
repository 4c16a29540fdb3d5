"""Perception: stitching rigs into ERP, thin-obstacle downsampling, the oracle backend and its noise models."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from fly360.cameras import cube_rig, dual_fisheye_rig, erp_rig, resample
from fly360.errors import Fly360Error
from fly360.perception import BACKENDS, Panorama, make_backend
from fly360.perception.downsample import downsample_depth
from fly360.perception.oracle import OracleBackend, blob_mask, local_min_max
from fly360.perception.panorama import Stitcher, stitch_depth, stitcher
from fly360.render import render
from fly360.scene.generators import generate
from fly360.scene.primitives import Cylinder, Plane, Scene, SceneBatch

MAX_RANGE = 30.0
H = 64  # ERP 64x128


@pytest.fixture(scope="module")
def park_view():
    scene = generate("park", 3, spawn_count=4)
    batch = SceneBatch.from_scenes([scene])
    pos = torch.tensor([scene.spawn_points[0]], dtype=torch.float32)
    rot = torch.eye(3)[None]
    ref = render(batch, erp_rig(H, 2 * H), pos, rot, MAX_RANGE, rgb=True)
    return batch, pos, rot, ref


@pytest.mark.parametrize("rig", [dual_fisheye_rig(128), cube_rig(64)], ids=["dual-fisheye", "cube"])
def test_stitched_panorama_matches_direct_erp_render(park_view, rig):
    batch, pos, rot, ref = park_view
    shot = render(batch, rig, pos, rot, MAX_RANGE, rgb=True)
    st = stitcher(rig, H)
    rgb, depth = st.rgb(shot.rgb), st.depth(shot.depth, max_range=MAX_RANGE)
    assert rgb.shape == (1, 3, H, 2 * H) and depth.shape == (1, H, 2 * H)
    assert bool(st.covered.all())  # 200-degree fisheyes and the cube see every ray
    truth_rgb, truth = ref.rgb[:, 0].permute(0, 3, 1, 2), ref.depth[:, 0]
    lo, hi = local_min_max(truth)
    smooth = hi <= lo * 1.05  # away from depth edges (silhouettes move by up to a source pixel)
    assert smooth.float().mean() > 0.5  # the ground near the horizon changes fast per pixel at 64x128
    err = (rgb - truth_rgb).abs().mean(1)
    # honest tolerances: resampling the textured shading costs a little colour everywhere and a lot at edges
    assert err.mean() < 0.01
    assert (err[smooth] < 0.05).float().mean() > 0.99
    rel = (depth - truth).abs() / truth
    assert (rel[smooth] < 0.02).float().mean() > 0.998
    assert rel.median() < 0.005
    # same rays as the reference resampler (which recomputes its grids every call)
    again = resample(shot.depth, rig, erp_rig(H, 2 * H), kind="depth", mode="nearest", max_range=MAX_RANGE)[:, 0]
    assert torch.allclose(depth, again, atol=1e-4)


def test_stitcher_is_cached_and_batched():
    rig = dual_fisheye_rig(32)
    assert stitcher(rig, 16) is stitcher(dual_fisheye_rig(32), 16)  # grids built once per (rig, size)
    assert stitcher(rig, 16) is not stitcher(rig, 8)
    st = Stitcher(rig, 16)
    x = torch.rand(3, 2, 32, 32) * 10 + 1
    both = st.depth(x)
    for i in range(3):
        assert torch.equal(both[i], st.depth(x[i : i + 1])[0])
    assert torch.equal(both, stitch_depth(x, rig, 16))


def test_stitcher_rejects_bad_input():
    st = stitcher(cube_rig(16), 8)
    with pytest.raises(Fly360Error, match=r"\(B, V, H, W, 3\)"):
        st.rgb(torch.rand(1, 6, 16, 16))
    with pytest.raises(Fly360Error, match="rig 'cube'"):
        st.depth(torch.rand(1, 2, 16, 16))
    bad = torch.rand(1, 6, 16, 16)
    bad[0, 0, 0, 0] = math.nan
    with pytest.raises(Fly360Error, match="finite"):
        st.depth(bad)
    with pytest.raises(Fly360Error, match="height"):
        Stitcher(cube_rig(16), 0)


# --- downsampling ---------------------------------------------------------------------------------------------


def test_min_pool_keeps_a_5cm_pole_that_resampling_loses():
    dist, radius = 6.0, 0.025  # a 5 cm pole 6 m ahead: 0.48 degrees, a sixth of a 64x128 pixel (2.8 degrees)
    lon = -2 * math.pi * 0.2 / 128  # inside low-res column 64, away from its centre
    pole = Cylinder((dist * math.cos(lon), dist * math.sin(lon), 1.5), radius, 1.5)
    batch = SceneBatch.from_scenes([Scene("pole", ground=Plane(0.0, "grass"), cylinders=[pole])])
    pos, rot = torch.tensor([[0.0, 0.0, 1.5]]), torch.eye(3)[None]
    high = render(batch, erp_rig(512, 1024), pos, rot, MAX_RANGE).depth[:, 0]
    direct = render(batch, erp_rig(64, 128), pos, rot, MAX_RANGE).depth[:, 0]
    pooled = downsample_depth(high)
    robust = downsample_depth(high, pool="quantile", q=0.05)
    bilinear = F.interpolate(high[:, None], size=(64, 128), mode="bilinear", align_corners=False)[:, 0]
    nearest = F.interpolate(high[:, None], size=(64, 128), mode="nearest")[:, 0]
    area_mean = F.interpolate(high[:, None], size=(64, 128), mode="area")[:, 0]
    # geometric truth for the blocks around the horizon: the ray toward the pole's axis at the latitude of the
    # block's high-res row nearest the horizon meets the pole at horizontal distance dist - radius
    lat_hi = math.pi / 2 - math.pi * (torch.arange(512, dtype=torch.float64) + 0.5) / 512
    for row in range(28, 36):
        near_lat = lat_hi[row * 8 : row * 8 + 8].abs().min()
        truth = (dist - radius) / math.cos(near_lat)
        assert abs(float(pooled[0, row, 64]) - truth) < 0.01
        assert abs(float(robust[0, row, 64]) - truth) < 0.02
        for lossy in (bilinear, nearest, area_mean, direct):
            assert float(lossy[0, row, 64]) > truth + 2.0  # missed, or blended toward the far background


def test_downsample_against_brute_force_blocks():
    g = torch.Generator().manual_seed(0)
    d = torch.rand(2, 16, 32, generator=g) * 20 + 0.5
    d[0, :4, :4] = 0.0  # a block with no measurement
    d[1, 5, 7] = 0.0  # one missing pixel is skipped, not read as 0 m
    out = downsample_depth(d, 4, 8)
    for b in range(2):
        for i in range(4):
            for j in range(8):
                blk = d[b, 4 * i : 4 * i + 4, 4 * j : 4 * j + 4]
                vals = blk[blk > 0]
                want = float(vals.min()) if vals.numel() else 0.0
                assert float(out[b, i, j]) == pytest.approx(want)
    assert out[0, 0, 0] == 0.0
    # area-weighted quantile: q = 0 is the min, q = 1 the max of measured values
    assert torch.allclose(downsample_depth(d, 4, 8, pool="quantile", q=0.0), out)
    hi = downsample_depth(d, 4, 8, pool="quantile", q=1.0)
    x = torch.where(d > 0, d, torch.zeros_like(d))
    assert torch.allclose(hi, F.max_pool2d(x[:, None], 4)[:, 0])


def test_quantile_ignores_one_flying_pixel_and_weights_by_area():
    d = torch.full((1, 8, 16), 10.0)
    d[0, 1, 1] = 0.5  # one outlier in a 4x4 block: 1/16 of its area
    assert float(downsample_depth(d, 2, 4)[0, 0, 0]) == 0.5
    assert float(downsample_depth(d, 2, 4, pool="quantile", q=0.1)[0, 0, 0]) == 10.0
    # solid angle: in the top block the polar row carries less area than the row below it
    d = torch.full((1, 4, 8), 10.0)
    d[0, 0, :4] = 1.0  # the polar row of block (0, 0), a quarter of its pixels but less of its area
    lat = math.pi / 2 - math.pi * (torch.arange(4) + 0.5) / 4
    share = float(torch.cos(lat[0]) / torch.cos(lat[:2]).sum())  # about 0.29 of the area vs 0.5 of the pixels
    below = downsample_depth(d, 2, 2, pool="quantile", q=share * 0.95)
    above = downsample_depth(d, 2, 2, pool="quantile", q=min(0.49, share * 1.05))
    assert float(below[0, 0, 0]) == 1.0 and float(above[0, 0, 0]) == 10.0


def test_downsample_errors():
    with pytest.raises(Fly360Error, match="does not divide"):
        downsample_depth(torch.ones(1, 100, 200))
    with pytest.raises(Fly360Error, match=r"\(B, H, W\)"):
        downsample_depth(torch.ones(100, 200))
    with pytest.raises(Fly360Error, match="finite"):
        downsample_depth(torch.full((1, 64, 128), math.inf))
    with pytest.raises(Fly360Error, match="pool"):
        downsample_depth(torch.ones(1, 128, 256), pool="mean")


# --- oracle ---------------------------------------------------------------------------------------------------


def _pano(depth: torch.Tensor) -> Panorama:
    b, h, w = depth.shape
    return Panorama(torch.zeros(b, 3, h, w), depth)


def test_oracle_without_noise_is_truth_and_needs_truth():
    d = torch.rand(2, 8, 16) * 10 + 1
    assert torch.equal(make_backend("oracle").estimate(_pano(d)), d)
    with pytest.raises(Fly360Error, match="truth depth"):
        make_backend("oracle").estimate(Panorama(torch.zeros(1, 3, 8, 16)))
    with pytest.raises(Fly360Error, match="noise model"):
        make_backend("oracle", noise="salt")


def test_gaussian_noise_statistics_match_the_paper_model():
    g = torch.Generator().manual_seed(1)
    d = torch.rand(4, 64, 128, generator=g, dtype=torch.float64) * 8 + 4  # far from 0: no clamping
    d[1] *= 2.0  # frames with different mean depth get proportionally different noise
    backend = make_backend("oracle", noise="gaussian", gamma=0.1, seed=5)
    eps = backend.estimate(_pano(d)) - d
    for i in range(4):
        sigma = 0.1 * float(d[i].mean())
        assert abs(float(eps[i].mean())) < 4 * sigma / math.sqrt(eps[i].numel())
        assert float(eps[i].std()) == pytest.approx(sigma, rel=0.03)
    # seeded: the same seed repeats the noise, another seed does not
    again = make_backend("oracle", noise="gaussian", gamma=0.1, seed=5).estimate(_pano(d)) - d
    other = make_backend("oracle", noise="gaussian", gamma=0.1, seed=6).estimate(_pano(d)) - d
    assert torch.equal(eps, again) and not torch.equal(eps, other)


def test_realistic_noise_edges_holes_and_scale():
    d = torch.full((64, 64, 128), 5.0)
    d[:, :, 40:60] = 2.0  # a near object: two vertical depth edges
    backend = OracleBackend("realistic", seed=3, scale_sigma=0.1, rel_sigma=0.0, hole_fraction=0.05, edge_prob=1.0)
    out = backend.estimate(_pano(d))
    holes = out == backend.max_range
    assert float(holes.float().mean()) == pytest.approx(0.05, abs=0.01)
    # interior pixels (no edge, no hole): one scale factor per frame, log-normal with sigma 0.1
    interior = out[:, 10:50, 80:120]
    ok = interior < backend.max_range
    scale = torch.stack([interior[i][ok[i]].median() / 5.0 for i in range(64)])
    per_frame = torch.stack([(interior[i][ok[i]] / 5.0 / scale[i] - 1).abs().max() for i in range(64)])
    assert float(per_frame.max()) < 1e-5
    assert float(torch.log(scale).std()) == pytest.approx(0.1, rel=0.25)
    # edge pixels land between the two sides (flying pixels), after the frame's scale
    edge = out[:, :, 39:41] / scale[:, None, None]
    edge = edge[out[:, :, 39:41] < backend.max_range]
    assert float(edge.min()) >= 2.0 - 1e-4 and float(edge.max()) <= 5.0 + 1e-4 and float(edge.std()) > 0.3


def test_blob_mask_covers_the_asked_share_in_blobs():
    m = blob_mask((2, 64, 128), 0.1, 8, torch.Generator().manual_seed(0))
    assert float(m.float().mean()) == pytest.approx(0.1, abs=0.005)
    # blobs, not salt: most hole pixels have a hole neighbour
    neighbour = m[:, :, 1:] & m[:, :, :-1]
    assert float(neighbour.sum()) > 0.8 * float(m.sum())


def test_make_backend_names_and_checkpoint_errors(tmp_path):
    assert BACKENDS == ("oracle", "panodepth", "unik3d")
    with pytest.raises(Fly360Error, match="unknown depth backend"):
        make_backend("midas")
    with pytest.raises(Fly360Error, match="does not exist"):
        make_backend("panodepth", checkpoint=tmp_path / "nope")
    with pytest.raises(Fly360Error, match="no checkpoint"):
        make_backend("oracle", checkpoint=tmp_path)


def test_panorama_rejects_bad_rgb():
    with pytest.raises(Fly360Error, match="twice as wide"):
        Panorama(torch.zeros(1, 3, 8, 8))
    bad = torch.zeros(1, 3, 8, 16)
    bad[0, 0, 0, 0] = math.nan
    with pytest.raises(Fly360Error, match="non-finite"):
        Panorama(bad)


def test_gaussian_noise_wrapper_and_input_shapes():
    from fly360.perception import backend_input_shape
    from fly360.perception.oracle import GaussianNoise

    class Fixed:
        name, input_shape = "fixed", (8, 16)

        def estimate(self, panorama: Panorama) -> torch.Tensor:
            return torch.full((panorama.batch_size, 8, 16), 10.0)

    noisy = GaussianNoise(Fixed(), 0.1, seed=2)
    out = noisy.estimate(Panorama(torch.zeros(200, 3, 8, 16)))
    assert float(out.mean()) == pytest.approx(10.0, abs=0.05) and float(out.std()) == pytest.approx(1.0, rel=0.05)
    assert noisy.name == "fixed+noise" and backend_input_shape(noisy) == (8, 16)
    assert backend_input_shape(make_backend("oracle")) is None
