"""The perception chain in the benchmark (``--depth``), the runtime suite, and ``fly360 depth-eval``."""

from __future__ import annotations

import json
import math

import pytest
import torch

from fly360.bench.methods import PerceptionController, make_controller
from fly360.bench.protocol import Setting, run
from fly360.bench.runtime import ControlInterface, measure_runtime
from fly360.cli import main
from fly360.control import PolicyController
from fly360.errors import Fly360Error
from fly360.perception import Panorama
from fly360.perception.chain import DepthChain
from fly360.perception.evaluate import MetricSums, depth_metrics
from fly360.policies import build, save
from fly360.tasks import TaskSpec

SPEC = TaskSpec("hover", "park", objects=2, speed=2.5, duration=1.0)


@pytest.fixture(scope="module")
def policy_dir(tmp_path_factory):
    torch.manual_seed(0)
    return str(save(build("fly360", height=16, width=32).eval(), tmp_path_factory.mktemp("pol") / "fly360"))


def test_oracle_chain_at_the_policy_size_reproduces_the_depth_path(policy_dir):
    plain = run(Setting(SPEC, "fly360", policy_dir, trials=2, seed=3, fast_policy=False))
    chain = run(Setting(SPEC, "fly360", policy_dir, trials=2, seed=3, fast_policy=False, depth="oracle"))
    for key in ("p", "v", "hit"):
        assert (plain.record[key] == chain.record[key]).all()


class SpyBackend:
    name = "spy"
    input_shape = (32, 64)

    def __init__(self) -> None:
        self.seen: list[tuple] = []

    def estimate(self, panorama: Panorama) -> torch.Tensor:
        rgb = panorama.rgb
        self.seen.append((tuple(rgb.shape), panorama.depth is None))
        b, _, h, w = rgb.shape
        out = torch.full((b, h, w), 9.0)
        out[:, h // 2, 5] = 1.5  # one thin near pixel: min-pooling must keep it
        return out


def test_chain_feeds_rgb_at_backend_size_and_min_pools_for_the_policy(policy_dir):
    base = make_controller("fly360", policy_dir, fast=False)
    spy = SpyBackend()
    ctl = PerceptionController(base, spy, timing=True)
    result = run(Setting(SPEC, "fly360", policy_dir, trials=2, seed=0), ctl)
    assert spy.seen and all(s == ((2, 3, 32, 64), True) for s in spy.seen)  # RGB only, no truth for a model
    depth = base.last_depth
    assert depth.shape == (2, 1, 16, 32)
    assert float(depth[0, 0, 8, 2]) == 1.5 and float(depth.max()) == 9.0 and int((depth == 1.5).sum()) == 2
    assert len(ctl.times["perception"]) == result.record["p"].shape[0]


def test_chain_refuses_what_it_cannot_feed(policy_dir, tmp_path):
    with pytest.raises(Fly360Error, match="ERP-input policies"):
        PerceptionController(PolicyController(build("cube6", size=16)), SpyBackend())
    with pytest.raises(Fly360Error, match="sees no depth"):
        make_controller("oracle", depth="oracle")
    with pytest.raises(Fly360Error, match="multiple of the policy"):
        make_controller("fly360", policy_dir, depth="oracle", depth_height=24)
    with pytest.raises(Fly360Error, match="does not exist"):
        make_controller("fly360", policy_dir, depth="panodepth", depth_checkpoint=str(tmp_path / "none"))
    chain = DepthChain(SpyBackend(), (16, 32), height=32)
    with pytest.raises(Fly360Error, match="32 rows"):
        chain(torch.zeros(1, 3, 16, 32))


def test_mavlink_control_interface_round_trips():
    from pymavlink.dialects.v20 import common

    iface = ControlInterface()
    raw = iface.encode(torch.tensor([1.5, -0.25, 0.5]))
    msg = common.MAVLink(None).decode(bytearray(raw))
    assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and msg.coordinate_frame == common.MAV_FRAME_BODY_NED
    assert (msg.vx, msg.vy, msg.vz) == pytest.approx((1.5, 0.25, -0.5))  # FLU -> FRD
    assert msg.type_mask & common.POSITION_TARGET_TYPEMASK_X_IGNORE and not msg.type_mask & 8  # vx used
    with pytest.raises(Fly360Error, match="non-finite"):
        iface.encode(torch.tensor([math.nan, 0.0, 0.0]))


def test_runtime_suite_times_p_d_c(policy_dir, tmp_path):
    doc = measure_runtime("fly360", policy_dir, depth="oracle", steps=8, warmup=2)
    assert [r["scenario"] for r in doc["rows"]] == ["simple-hovering", "challenging-chasing"]
    for r in doc["rows"]:
        assert r["camera"] == "dual-fisheye" and r["panorama"] == [16, 32]
        for key in ("p_ms", "d_ms", "c_ms"):
            assert r[key]["steps"] == 6 and 0 < r[key]["median"] < 1e4
        assert r["mavlink_bytes_per_step"] > 50
    code = main(["bench", "--suite", "runtime", "--method", "fly360", "--checkpoint", policy_dir, "--depth", "oracle",
                 "--steps", "7", "--camera", "erp", "--out", str(tmp_path / "rt")])  # fmt: skip
    assert code == 0 and "| simple-hovering |" in (tmp_path / "rt" / "runtime.md").read_text()
    assert main(["bench", "--suite", "runtime", "--method", "fly360", "--out", str(tmp_path / "x")]) == 2


def test_metrics_against_closed_form():
    truth = torch.tensor([[[2.0, 4.0, 30.0, 10.0]]])
    est = torch.tensor([[[3.0, 4.0, 1.0, 7.0]]])  # the 30 m pixel (max range) is left out
    m = depth_metrics(est, truth, 30.0)
    assert m["pixels"] == 3
    assert m["abs_rel"] == pytest.approx((0.5 + 0.0 + 0.3) / 3)
    assert m["rmse"] == pytest.approx(math.sqrt((1 + 0 + 9) / 3))
    assert m["delta1"] == pytest.approx(1 / 3)  # 3/2 and 10/7 are beyond 1.25
    pooled = MetricSums()
    pooled.add(est[..., :2], truth[..., :2], 30.0)
    pooled.add(est[..., 2:], truth[..., 2:], 30.0)
    assert pooled.result() == pytest.approx(m)
    with pytest.raises(Fly360Error, match="non-finite"):
        depth_metrics(torch.full_like(truth, math.nan), truth, 30.0)


def test_depth_eval_cli_end_to_end(tmp_path):
    out = tmp_path / "exact"
    args = ["depth-eval", "--depth", "oracle", "--worlds", "1", "--views", "2", "--depth-height", "32"]
    assert main([*args, "--out", str(out)]) == 0
    doc = json.loads((out / "depth_eval.json").read_text())
    assert doc["overall"]["abs_rel"] == 0.0 and doc["overall"]["delta1"] == 1.0 and doc["overall"]["pixels"] > 500
    assert doc["per_world"][0]["world"] == "park-0000" and doc["latency_ms"]["samples"] == 2
    assert (out / "example.png").stat().st_size > 1000 and "| **all** |" in (out / "depth_eval.md").read_text()
    noisy = tmp_path / "noisy"
    assert main([*args, "--noise", "gaussian", "--gamma", "0.05", "--out", str(noisy)]) == 0
    rmse = json.loads((noisy / "depth_eval.json").read_text())["overall"]["rmse"]
    assert 0.2 < rmse < 2.0  # 0.05 x a mean depth of some 10-25 m
    assert main(["depth-eval", "--depth", "panodepth", "--depth-checkpoint", str(tmp_path / "no"), "--out",
                 str(tmp_path / "e")]) == 2  # fmt: skip
