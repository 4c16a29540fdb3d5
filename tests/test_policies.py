"""Policy networks: registry, shapes, declared rigs, recurrence and reset, gradient flow, parameter counts."""

import math

import pytest
import torch

from fly360.errors import Fly360Error
from fly360.policies import OBS_DIM, build, encode_depth, list_policies
from fly360.policies.base import block_max
from fly360.spherical import SphereConv2d, SphericalPad

NAMES = list_policies()
RECURRENT = [n for n in NAMES if n != "vit-fc"]


# reduced input sizes keep the behavioural tests fast; the default sizes are covered by the shape tests
SMALL = {
    "fly360": {"height": 16, "width": 32},
    "fly360-planar": {"height": 16, "width": 32},
    "fly360-joint": {"height": 16, "width": 32, "hidden": 32, "depth_channels": [8, 12, 16]},
    "zhang2025-cnn": {"height": 24, "width": 32, "pool": 2},
    "vit-lstm": {},  # smaller inputs shrink the reduced key map to one token (no gradient to q, k)
    "vit-fc": {},
    "cube6": {"size": 16},
    "fisheye4": {"size": 16},
}


def _inputs(model, batch, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(batch, *model.spec.depth_shape, generator=g), torch.randn(batch, OBS_DIM, generator=g)


def test_registry_holds_every_network_of_the_paper():
    paper = {"fly360", "fly360-planar", "zhang2025-cnn", "vit-lstm", "vit-fc", "cube6", "fisheye4"}
    assert set(NAMES) == paper | {"fly360-joint"}  # + the joint depth-policy ablation


@pytest.mark.parametrize("name", NAMES)
def test_shapes_and_declared_rig(name):
    model = build(name).eval()
    rig = model.spec.make_rig()
    per_view = 3 if model.spec.modality == "rgb" else 1
    assert (rig.num_views * per_view, *rig.image_shape) == model.spec.depth_shape
    depth, obs = _inputs(model, 3)
    out, state = model(depth, obs, model.initial_state(3))
    assert out.shape == (3, 6) and torch.isfinite(out).all()
    assert tuple(s.shape for s in state) == tuple((3, *s) for s in model.state_shapes())
    assert len(state) == len(model.state_names)


def test_declared_inputs():
    specs = {n: build(n).spec for n in NAMES}
    assert (specs["fly360"].rig, specs["fly360"].depth_shape) == ("erp", (1, 64, 128))
    assert (specs["zhang2025-cnn"].rig, specs["zhang2025-cnn"].fov_deg) == ("pinhole", 90.0)
    assert specs["vit-lstm"].depth_shape == (1, 60, 90)
    assert (specs["cube6"].rig, specs["cube6"].channels) == ("cube", 6)
    assert (specs["fisheye4"].rig, specs["fisheye4"].channels) == ("fisheye4", 4)


@pytest.mark.parametrize("name", NAMES)
def test_batch_entries_are_independent(name):
    model = build(name, **SMALL[name]).eval()
    depth, obs = _inputs(model, 3, seed=1)
    state = tuple(torch.randn_like(s) for s in model.initial_state(3))
    with torch.no_grad():
        out, new = model(depth, obs, state)
        out1, new1 = model(depth[1:2], obs[1:2], tuple(s[1:2] for s in state))
    assert torch.allclose(out[1:2], out1, atol=1e-5)
    for a, b in zip(new, new1, strict=True):
        assert torch.allclose(a[1:2], b, atol=1e-5)


@pytest.mark.parametrize("name", NAMES)
def test_recurrence_and_reset(name):
    model = build(name, **SMALL[name]).eval()
    depth, obs = _inputs(model, 2, seed=2)
    with torch.no_grad():
        fresh, state = model(depth, obs, model.initial_state(2))
        second, state = model(depth, obs, state)
        assert torch.equal(model(depth, obs, None)[0], fresh)  # None means a fresh episode
        if name in RECURRENT:
            assert not torch.allclose(second, fresh, atol=1e-7)  # the memory matters
        else:
            assert torch.allclose(second, fresh) and state == ()
        state = model.reset(state, torch.tensor([True, False]))
        if state:
            assert all(s[0].abs().max() == 0 and s[1].abs().max() > 0 for s in state)
        again, _ = model(depth, obs, state)
    assert torch.allclose(again[0], fresh[0], atol=1e-6)
    if name in RECURRENT:
        assert not torch.allclose(again[1], fresh[1], atol=1e-7)


@pytest.mark.parametrize("name", NAMES)
def test_gradients_reach_every_parameter_through_time(name):
    torch.manual_seed(3)
    model = build(name, **SMALL[name]).train()
    state = model.initial_state(2)
    loss = 0.0
    for t in range(3):
        depth, obs = _inputs(model, 2, seed=10 + t)
        out, state = model(depth, obs, state)
        loss = loss + out.square().sum()
    loss.backward()
    for pname, p in model.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), pname
        assert p.grad.abs().sum() > 0, pname


def test_encode_depth_closed_form():
    d = torch.tensor([3.0, 0.1, 0.3, 24.0, 100.0, float("nan"), float("inf")])
    want = torch.tensor([0.4, 9.4, 9.4, 3 / 24 - 0.6, 3 / 24 - 0.6, 3 / 24 - 0.6, 3 / 24 - 0.6])
    assert torch.allclose(encode_depth(d), want)
    noisy = encode_depth(torch.full((10000,), 3.0), noise_std=0.02, generator=torch.Generator().manual_seed(0))
    assert abs(noisy.mean().item() - 0.4) < 2e-3 and abs(noisy.std().item() - 0.02) < 2e-3


def test_block_noise_reaches_a_pooling_network_as_its_own_pixel_noise():
    """Per-pixel draws come out of a 4x4 max-pool as the max of 16 (mean +1.77 std, 0.55 of the spread); one
    draw per block comes out as N(0, std), so the pooled input is unbiased."""
    from fly360.errors import Fly360Error

    depth, std, g = torch.full((8, 1, 64, 128), 3.0), 0.02, torch.Generator().manual_seed(0)
    per_pixel = torch.nn.functional.max_pool2d(encode_depth(depth, std, g), 4) - 0.4
    per_block = encode_depth(depth, std, g, noise_block=4)
    pooled = torch.nn.functional.max_pool2d(per_block, 4) - 0.4
    assert abs(pooled.mean().item()) < 1e-3 and abs(pooled.std().item() - std) < 1e-3
    assert abs(per_pixel.mean().item() - 1.766 * std) < 1e-3 and abs(per_pixel.std().item() - 0.545 * std) < 1e-3
    blocks = per_block.reshape(8, 1, 16, 4, 32, 4)
    assert torch.equal(blocks, blocks[:, :, :, :1, :, :1].expand_as(blocks))  # constant within each block
    assert torch.equal(encode_depth(depth, 0.0, noise_block=4), encode_depth(depth))  # no noise, no effect
    with pytest.raises(Fly360Error, match="noise_block 5 must be >= 1 and divide the image 64x128"):
        encode_depth(depth, std, noise_block=5)


@pytest.mark.parametrize("shape, k", [((16, 1, 64, 128), 4), ((3, 6, 33, 65), 2), ((2, 5, 7), 3), ((1, 1, 8, 8), 1)])
def test_block_max_is_max_pool2d(shape, k):
    x = torch.randn(shape, generator=torch.Generator().manual_seed(k))
    assert torch.equal(block_max(x, k), torch.nn.functional.max_pool2d(x, k))  # a remainder is dropped alike
    with pytest.raises(Fly360Error, match="has no full 8x8 block"):
        block_max(torch.zeros(1, 4, 16), 8)


def test_encode_depth_passes_gradients_to_the_depth():
    d = torch.tensor([0.1, 3.0, 30.0], requires_grad=True)
    (g,) = torch.autograd.grad(encode_depth(d, 0.02, torch.Generator().manual_seed(0)).sum(), d)
    assert torch.allclose(g, torch.tensor([0.0, -3.0 / 9.0, 0.0]))  # d/dd 3/d inside the clamp, 0 outside


def _conv(cin, cout, k):
    return cin * cout * k * k + cout


def _gru(h):
    return 2 * 3 * h * h + 2 * 3 * h


def test_fly360_parameter_count_from_the_table():
    """Closed-form count: convs of the table, flatten -> 256, obs 10 -> 256, GRUCell 256, head 6."""
    convs = _conv(1, 32, 3) + _conv(32, 64, 3) + _conv(64, 64, 3) + _conv(64, 64, 2) + _conv(64, 128, 3)
    convs += _conv(128, 128, 3)
    rest = (10 * 256 + 256) + _gru(256) + (256 * 6 + 6)
    # spherical "same" padding: 64x128 -> 32x64 -> 16x32 -> 16x32 -> 8x16 -> 8x16 -> 8x16
    assert build("fly360").num_parameters() == convs + (128 * 8 * 16 * 256 + 256) + rest
    # no padding: SphereConv still halves (32x64, 16x32), then 14x30 -> 7x15 -> 5x13 -> 3x11
    assert build("fly360", padding="none").num_parameters() == convs + (128 * 3 * 11 * 256 + 256) + rest
    # planar convs without padding: 31x63 -> 15x31 -> 13x29 -> 6x14 -> 4x12 -> 2x10: the official ~1.35 M
    planar = build("fly360-planar", padding="none").num_parameters()
    assert planar == convs + (128 * 2 * 10 * 256 + 256) + rest
    assert math.isclose(planar, 1.35e6, rel_tol=0.01)


def test_fly360_uses_two_sphereconvs_and_planar_none():
    count = {n: sum(isinstance(m, SphereConv2d) for m in build(n).modules()) for n in ("fly360", "fly360-planar")}
    assert count == {"fly360": 2, "fly360-planar": 0}


def test_spherical_pad_reads_true_neighbours():
    h, w = 4, 8
    x = torch.arange(h * w, dtype=torch.float32).reshape(1, 1, h, w)
    y = SphericalPad(1)(x)[0, 0]
    assert y.shape == (h + 2, w + 2)
    for j in range(w):
        assert y[0, j + 1] == x[0, 0, 0, (j + w // 2) % w]  # across the north pole: same row, lon + pi
        assert y[-1, j + 1] == x[0, 0, -1, (j + w // 2) % w]
    assert torch.equal(y[1:-1, 0], x[0, 0, :, -1]) and torch.equal(y[1:-1, -1], x[0, 0, :, 0])  # longitude wraps


def test_bad_builds_and_inputs_are_refused():
    with pytest.raises(Fly360Error, match="unknown policy"):
        build("fly361")
    with pytest.raises(Fly360Error, match="no option"):
        build("fly360", depth=3)
    with pytest.raises(Fly360Error, match="padding"):
        build("fly360", padding="reflect")
    with pytest.raises(Fly360Error, match="integer"):
        build("cube6", size=64.5)
    with pytest.raises(Fly360Error, match="too small"):
        build("zhang2025-cnn", height=8, width=8)
    model = build("fly360")
    with pytest.raises(Fly360Error, match="depth must be"):
        model(torch.zeros(1, 1, 32, 64), torch.zeros(1, OBS_DIM))
    with pytest.raises(Fly360Error, match="observation"):
        model(torch.zeros(1, 1, 64, 128), torch.zeros(1, 9))
    with pytest.raises(Fly360Error, match="state"):
        model(torch.zeros(2, 1, 64, 128), torch.zeros(2, OBS_DIM), model.initial_state(1))


def test_pool_option_equals_the_network_on_the_max_pooled_image():
    pooled = build("fly360", height=32, width=64, pool=2).eval()
    small = build("fly360", height=16, width=32).eval()
    small.load_state_dict(pooled.state_dict())
    depth, obs = _inputs(pooled, 2, seed=4)
    with torch.no_grad():
        a, _ = pooled(depth, obs)
        b, _ = small(torch.nn.functional.max_pool2d(depth, 2), obs)
    assert pooled.spec.depth_shape == (1, 32, 64) and torch.allclose(a, b, atol=1e-6)


def test_untrained_encoder_passes_a_near_obstacle_through() -> None:
    """At initialisation a 0.3 m sphere 1.5 m away must visibly change the visual embedding: with PyTorch's
    default (shrinking) conv init it changed it by ~1% and training learnt to ignore the image."""
    torch.manual_seed(0)
    policy = build("fly360", height=64, width=128, pool=4, hidden=128)
    lat = torch.linspace(90, -90, 64)[:, None].expand(64, 128)
    ground = 1.5 / torch.sin(torch.deg2rad(-lat)).clamp_min(1e-3)  # flat ground 1.5 m below
    depth = torch.where(lat < 0, ground.clamp_max(30.0), torch.full_like(ground, 30.0))[None, None]
    near = depth.clone()
    near[..., 28:36, 60:68] = 1.2  # ~23 degrees across, straight ahead
    with torch.no_grad():
        vis = policy.vis_proj(policy.encoder(policy.pool(encode_depth(torch.cat([depth, near])))))
    assert (vis[1] - vis[0]).norm() > 0.05 * vis[0].norm()


def test_motion_channel_is_the_change_over_lag_steps_and_starts_at_zero():
    """``motion_lag=L``: the encoder sees ``[x_t, x_t - x_{t-L}]`` of the pooled input, with 0 change until L
    frames are held; a reset starts that count again for its entry only."""
    torch.manual_seed(0)
    lag = 2
    model = build("fly360", height=32, width=64, pool=2, hidden=32, motion_lag=lag).eval()
    assert model.state_names == ("h", "past", "frames")
    seen = []
    model.encoder.register_forward_pre_hook(lambda _m, args: seen.append(args[0].clone()))
    frames = [torch.randn(2, 1, 32, 64) for _ in range(6)]
    pooled = [torch.nn.functional.max_pool2d(f, 2) for f in frames]
    state = None
    with torch.no_grad():
        for t, f in enumerate(frames):
            if t == 4:
                state = model.reset(state, torch.tensor([True, False]))
            _, state = model(f, torch.zeros(2, OBS_DIM), state)
    for t, x in enumerate(seen):
        assert x.shape == (2, 2, 16, 32) and torch.equal(x[:, :1], pooled[t])
        for b in range(2):
            since_reset = t - 4 if (b == 0 and t >= 4) else t
            want = pooled[t][b] - pooled[t - lag][b] if since_reset >= lag else torch.zeros_like(pooled[t][b])
            torch.testing.assert_close(x[b, 1:], want)
    assert seen[5][0, 1].abs().max() == 0 and seen[5][1, 1].abs().max() > 0
    with pytest.raises(Fly360Error, match="motion_lag"):
        build("fly360", motion_lag=-1)
