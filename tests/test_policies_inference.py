"""The deployment fast path: exact restructuring in fp32, bounded action error in reduced precision, same API."""

from __future__ import annotations

import pytest
import torch

from fly360.errors import Fly360Error
from fly360.policies import OBS_DIM, build
from fly360.policies.inference import (
    PROJ_DTYPES,
    InferencePolicy,
    bf16_packing_supported,
    bf16_supported,
    optimize_for_inference,
    park_sequence,
    rescale_to_unit_activations,
    rollout,
)

ACTION_TOL = 1e-2  # m/s, on actions with an RMS of 2 m/s
needs_bf16 = pytest.mark.skipif(not bf16_supported(), reason="CPU has no native bf16 (AVX512-BF16/AMX)")
needs_bf16_packing = pytest.mark.skipif(not bf16_packing_supported(), reason="oneDNN packs no bf16 weights on this CPU")


def _proj_param(conv_dtype: str, proj_dtype: str):
    marks = [needs_bf16] if conv_dtype == "bfloat16" else []
    if proj_dtype == "bfloat16":
        marks.append(needs_bf16_packing)
    return pytest.param(conv_dtype, proj_dtype, marks=marks)


def _random_sequence(policy, steps: int, batch: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Encoded-depth-like inputs in the encoding's range [-0.475, 9.4]: mostly far, some near obstacles."""
    g = torch.Generator().manual_seed(seed)
    metres = 0.3 + 23.7 * torch.rand(steps, batch, *policy.spec.depth_shape, generator=g) ** 2
    return 3.0 / metres - 0.6, torch.randn(steps, batch, OBS_DIM, generator=g)


@pytest.fixture(scope="module")
def park_policy():
    """``fly360`` with trained-scale activations (unit RMS per layer, 2 m/s action RMS) and park-scene inputs."""
    torch.manual_seed(0)
    policy = build("fly360").eval()
    depth, obs = park_sequence(policy, steps=12)
    rescale_to_unit_activations(policy, depth, obs, action_rms=2.0)
    reference, h = rollout(policy, depth, obs)
    return policy, depth, obs, reference, h


@pytest.mark.parametrize(
    ("name", "overrides", "batch"),
    [
        ("fly360", {"height": 32, "width": 64, "pool": 2, "hidden": 64}, 3),
        ("fly360", {"height": 32, "width": 64, "pool": 2, "hidden": 64, "motion_lag": 2}, 3),
        ("fly360", {"padding": "none", "hidden": 32}, 2),
        ("fly360-planar", {"height": 32, "width": 64}, 1),
        ("zhang2025-cnn", {}, 2),
        ("cube6", {"size": 16, "hidden": 32}, 2),
    ],
)
def test_fp32_fast_path_equals_the_network(name, overrides, batch):
    """fp32 everywhere: the same function up to summation order, over a recurrent sequence, any batch size."""
    torch.manual_seed(1)
    policy = build(name, **overrides).eval()
    rescale_to_unit_activations(policy, *_random_sequence(policy, 3, 2, seed=2))
    fast = optimize_for_inference(policy, "float32", "float32")
    depth, obs = _random_sequence(policy, 5, batch)
    want, h_want = rollout(policy, depth, obs)
    got, h_got = rollout(fast, depth, obs)
    scale = want.abs().max()
    assert scale > 0.1  # actions of order one, so the tolerance below means something
    torch.testing.assert_close(got, want, atol=1e-5 * scale, rtol=1e-5)
    torch.testing.assert_close(h_got, h_want, atol=1e-5, rtol=1e-5)


def test_convolutions_are_packed_for_each_thread_count_and_batch_they_meet():
    """oneDNN's packed layout suits one (threads, batch) pair: the benchmark builds its policy at the default
    thread count and steps every trial as one batch on one thread. Each pair met gets its own packing, and
    the actions stay those of the network whichever pair comes first."""
    from fly360.policies.inference import _ConvStage

    torch.manual_seed(3)
    policy = build("fly360", height=32, width=64, pool=2, hidden=64).eval()
    rescale_to_unit_activations(policy, *_random_sequence(policy, 3, 2, seed=4))
    fast = optimize_for_inference(policy, "float32", "float32")
    before = torch.get_num_threads()
    built = (before, 1)  # packed when built, for a runtime's batch of one
    try:
        for threads, batch in ((2, 3), (1, 1), (1, 3), (2, 3)):
            torch.set_num_threads(threads)
            depth, obs = _random_sequence(policy, 3, batch, seed=threads + batch)
            want = rollout(policy, depth, obs)[0]
            torch.testing.assert_close(rollout(fast, depth, obs)[0], want, atol=1e-5 * want.abs().max(), rtol=1e-5)
    finally:
        torch.set_num_threads(before)
    convs = [s for s in fast.stages if isinstance(s, _ConvStage)]
    assert len(convs) >= 2 and all(set(c.packed) == {built, (2, 3), (1, 1), (1, 3)} for c in convs)


@pytest.mark.parametrize(
    ("conv_dtype", "proj_dtype"),
    [_proj_param(c, p) for c in ("float32", "bfloat16") for p in PROJ_DTYPES],
)
def test_reduced_precision_action_error_is_bounded(park_policy, conv_dtype, proj_dtype):
    """Actions of the park flight (RMS 2 m/s) within 1e-2 m/s of the fp32 network at every step."""
    policy, depth, obs, reference, h = park_policy
    fast = optimize_for_inference(policy, conv_dtype, proj_dtype)
    got, h_got = rollout(fast, depth, obs)
    err = (got - reference).abs()
    assert err.max() < ACTION_TOL
    assert err.mean() < ACTION_TOL / 4
    assert (h_got - h).abs().max() < 0.05  # GRU state in (-1, 1)
    if (conv_dtype, proj_dtype) == ("float32", "float32"):
        assert err.max() < 1e-5


def test_rescaled_reference_is_a_fair_stand_in(park_policy):
    """The accuracy test runs on actions of realistic size, not on a near-zero fresh head."""
    _, depth, _, reference, _ = park_policy
    assert depth.shape[2:] == (1, 64, 128) and depth.std() > 0.05  # a real scene, not a constant image
    torch.testing.assert_close(reference.pow(2).mean().sqrt(), torch.tensor(2.0), rtol=1e-4, atol=0)


def test_contract_matches_the_policy_api():
    policy = build("fly360", height=32, width=64, hidden=32).eval()
    fast = optimize_for_inference(policy)
    assert isinstance(fast, InferencePolicy)
    assert fast.spec == policy.spec and fast.state_shapes() == policy.state_shapes()
    assert fast.num_parameters() == policy.num_parameters()
    depth, obs = _random_sequence(policy, 1, 4)
    action, (h,) = fast(depth[0], obs[0])  # state None -> fresh episode
    assert action.shape == (4, 6) and h.shape == (4, 32) and not action.requires_grad
    h = fast.reset((h,), torch.tensor([True, False, False, True]))[0]
    assert (h[0] == 0).all() and (h[1] != 0).any()
    with pytest.raises(Fly360Error, match="depth must be"):
        fast(depth[0, :, :, :16], obs[0])
    with pytest.raises(Fly360Error, match="state must have shapes"):
        fast(depth[0], obs[0], (torch.zeros(4, 31),))


def test_is_a_snapshot_and_leaves_the_source_untouched():
    policy = build("zhang2025-cnn").eval()
    before = {k: v.clone() for k, v in policy.state_dict().items()}
    fast = optimize_for_inference(policy, "float32", "float32")
    depth, obs = _random_sequence(policy, 2, 1)
    first, _ = rollout(fast, depth, obs)
    assert all(torch.equal(before[k], v) for k, v in policy.state_dict().items())
    assert all(p.requires_grad for p in policy.parameters())
    with torch.no_grad():
        for p in policy.parameters():
            p.add_(1.0)
    torch.testing.assert_close(rollout(fast, depth, obs)[0], first, rtol=0, atol=0)


def test_bad_requests_are_refused():
    with pytest.raises(Fly360Error, match="only conv-GRU"):
        optimize_for_inference(build("vit-fc"))
    with pytest.raises(Fly360Error, match="proj_dtype"):
        optimize_for_inference(build("zhang2025-cnn"), proj_dtype="int4")
    with pytest.raises(Fly360Error, match="conv_dtype"):
        optimize_for_inference(build("zhang2025-cnn"), conv_dtype="float64")


def test_bf16_on_a_cpu_that_cannot_pack_it_is_refused_by_name(monkeypatch):
    import fly360.policies.inference as inference

    monkeypatch.setattr(inference, "bf16_packing_supported", lambda: False)  # what an AVX2-only CPU reports
    with pytest.raises(Fly360Error, match="proj_dtype 'bfloat16' needs .*AVX-512.*use 'float16' or 'int8'"):
        optimize_for_inference(build("zhang2025-cnn"), "float32", "bfloat16")
    with pytest.raises(Fly360Error, match="conv_dtype 'bfloat16' needs .*AVX-512.*use 'float32'"):
        optimize_for_inference(build("zhang2025-cnn"), "bfloat16", "int8")
    assert isinstance(optimize_for_inference(build("zhang2025-cnn"), "float32", "int8"), InferencePolicy)
