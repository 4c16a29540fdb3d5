"""panodepth: network output range and parametrisation, the backend's resolution handling and input checks,
checkpoints and their refusals, training data, and `fly360 train-depth` (learning, resume, CLI)."""

import json
import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from safetensors.torch import load_file, save_file

from fly360.cli import main
from fly360.errors import Fly360Error
from fly360.perception import Panorama
from fly360.perception.depth_data import DataConfig, sample_batch
from fly360.perception.panodepth import (
    DEFAULT_WEIGHTS,
    PanoDepthConfig,
    PanoDepthNet,
    load_backend,
    load_network,
    save_network,
)
from fly360.perception.train_depth import DepthTrainer, depth_loss, depth_metrics, preset

SMALL = PanoDepthConfig(height=16, width=32, channels=(4, 8, 8))


def _net(seed=0, config=SMALL, head_gain=300.0):
    """A random network whose output varies over metres (a fresh one starts near ``init_depth`` everywhere)."""
    torch.manual_seed(seed)
    net = PanoDepthNet(config).eval()
    with torch.no_grad():
        net.head[1].weight.mul_(head_gain)
    return net


def _rgb(b, h, w, seed=0):
    return torch.rand(b, 3, h, w, generator=torch.Generator().manual_seed(seed))


# ----- network -----
def test_output_is_metric_bounded_and_starts_at_init_depth():
    net = _net()
    with torch.no_grad():
        d = net(_rgb(3, 16, 32))
        assert d.shape == (3, 16, 32) and torch.isfinite(d).all()
        assert float(d.min()) >= SMALL.min_depth - 1e-6 and float(d.max()) <= SMALL.max_depth + 1e-4
        head = net.head[1]
        head.weight.zero_()  # closed form: 1/d = 1/max + sigmoid(bias) (1/min - 1/max)
        assert torch.allclose(net(_rgb(2, 16, 32)), torch.full((2, 16, 32), SMALL.init_depth), rtol=1e-5)
        for bias, want in ((40.0, SMALL.min_depth), (-40.0, SMALL.max_depth)):
            head.bias.fill_(bias)
            assert torch.allclose(net(_rgb(1, 16, 32)), torch.full((1, 16, 32), want), rtol=1e-4)
        head.bias.fill_(0.3)
        inv = 1 / SMALL.max_depth + (1 / (1 + math.exp(-0.3))) * (1 / SMALL.min_depth - 1 / SMALL.max_depth)
        assert torch.allclose(net(_rgb(1, 16, 32)), torch.full((1, 16, 32), 1 / inv), rtol=1e-5)


def test_no_per_frame_normalisation_and_batch_independence():
    net = _net(1)
    x = _rgb(3, 16, 32, seed=1)
    with torch.no_grad():
        both = net(x)
        assert torch.allclose(net(x[1:2]), both[1:2], atol=1e-5)
        assert float(both.std()) > 0.1
        assert not torch.allclose(net(x * 0.5), both, rtol=0.01)  # a darker image is not renormalised away


def test_longitude_seam_is_not_a_border():
    """Rolling the panorama in longitude rolls the depth (circular padding everywhere, stride-aligned roll)."""
    net = _net(2)
    x = _rgb(1, 16, 32, seed=2)
    shift = 4  # a multiple of the coarsest level's stride
    with torch.no_grad():
        assert torch.allclose(net(torch.roll(x, shift, -1)), torch.roll(net(x), shift, -1), atol=1e-5)


def test_bad_network_options_are_refused():
    for bad in ({"height": 16, "width": 30}, {"height": 18, "width": 36, "channels": (4, 8, 8)},
                {"channels": ()}, {"min_depth": 2.0, "init_depth": 1.0}):  # fmt: skip
        with pytest.raises(Fly360Error, match="panodepth"):
            PanoDepthConfig(**bad)
    with pytest.raises(Fly360Error, match="unknown network option"):
        PanoDepthConfig.from_dict({"layers": 3})
    with pytest.raises(Fly360Error, match="takes"):
        _net()(_rgb(1, 32, 64))


def test_default_network_is_small_and_fast_enough():
    net = PanoDepthNet().eval()
    assert net.num_parameters() < 500_000  # a few MB of float32 at most
    x = _rgb(1, 64, 128)
    with torch.no_grad():
        net(x)
        import time

        best = math.inf
        for _ in range(5):
            t0 = time.perf_counter()
            net(x)
            best = min(best, time.perf_counter() - t0)
    assert best < 0.1  # generous on a loaded shared core; measured ~9 ms quiet (docs)


# ----- backend -----
def test_backend_matches_network_and_handles_other_resolutions(tmp_path):
    net = _net(3)
    save_network(net, tmp_path / "ck")
    backend = load_backend(tmp_path / "ck")
    assert backend.name == "panodepth"
    x = _rgb(2, 16, 32, seed=3)
    with torch.no_grad():
        native = net(x)
    assert torch.equal(backend.estimate(Panorama(x)), native)
    # a 2x larger panorama made of 2x2 blocks: area averaging gives back x exactly, so the depth is the
    # native one brought up bilinearly in inverse depth
    big = x.repeat_interleave(2, -2).repeat_interleave(2, -1)
    up = backend.estimate(Panorama(big))
    assert up.shape == (2, 32, 64)
    want = 1 / F.interpolate(1 / native[:, None], size=(32, 64), mode="bilinear", align_corners=False)[:, 0]
    assert torch.allclose(up, want, rtol=1e-5)
    assert float(up.min()) >= float(native.min()) - 1e-5 and float(up.max()) <= float(native.max()) + 1e-5
    small = backend.estimate(Panorama(_rgb(1, 8, 16)))
    assert small.shape == (1, 8, 16) and torch.isfinite(small).all()


def test_backend_refuses_bad_input(tmp_path):
    save_network(_net(), tmp_path / "ck")
    backend = load_backend(tmp_path / "ck")
    with pytest.raises(Fly360Error, match="Panorama"):
        backend.estimate(_rgb(1, 16, 32))
    bad = {
        "twice as wide": torch.rand(1, 3, 16, 16),
        r"\(B, 3, H, W\)": torch.rand(1, 1, 16, 32),
        "non-finite": torch.full((1, 3, 16, 32), float("nan")),
        r"in \[0, 1\]": torch.full((1, 3, 16, 32), 2.0),
        "uint8": torch.zeros(1, 3, 16, 32, dtype=torch.uint8),
    }
    for message, rgb in bad.items():
        with pytest.raises(Fly360Error, match=message):
            backend.estimate(Panorama(rgb))


# ----- checkpoints -----
def test_checkpoint_round_trip_and_run_directory(tmp_path):
    net = _net(4)
    save_network(net, tmp_path / "run" / "checkpoint", iteration=7)
    loaded = load_network(tmp_path / "run" / "checkpoint")
    x = _rgb(1, 16, 32)
    with torch.no_grad():
        assert torch.equal(loaded(x), net(x))
    assert loaded.config == SMALL
    cfg = json.loads((tmp_path / "run" / "checkpoint" / "config.json").read_text())
    assert cfg["format"] == "fly360-panodepth" and cfg["meta"]["iteration"] == 7
    assert load_backend(tmp_path / "run").config == SMALL  # a run directory stands for its checkpoint/


def test_checkpoint_refusals_name_the_problem(tmp_path):
    with pytest.raises(Fly360Error, match="not a directory.*train-depth"):
        load_backend(tmp_path / "nope")
    ck = save_network(_net(), tmp_path / "ck")
    cfg_path, w_path = ck / "config.json", ck / "model.safetensors"
    good_cfg, good_w = cfg_path.read_text(), w_path.read_bytes()

    def broken(edit_cfg=None, weights=None):
        cfg = json.loads(good_cfg)
        if edit_cfg:
            edit_cfg(cfg)
        cfg_path.write_text(json.dumps(cfg))
        w_path.write_bytes(good_w if weights is None else weights)

    broken(lambda c: c.update(format="fly360-policy"))
    with pytest.raises(Fly360Error, match="policy checkpoint"):
        load_backend(ck)
    broken(lambda c: c.update(format_version=99))
    with pytest.raises(Fly360Error, match="format_version"):
        load_backend(ck)
    broken(lambda c: c["network"].update(channels=[4, 8, 16]))
    with pytest.raises(Fly360Error, match="tensor .* is"):
        load_backend(ck)
    broken(lambda c: c["network"].update(depth=3))
    with pytest.raises(Fly360Error, match="unknown network option"):
        load_backend(ck)
    broken(weights=good_w[: len(good_w) // 2])
    with pytest.raises(Fly360Error, match="corrupt or truncated"):
        load_backend(ck)
    broken()
    tensors = load_file(str(w_path))
    tensors["head.1.bias"] = torch.tensor([float("nan")])
    save_file(tensors, str(w_path))
    with pytest.raises(Fly360Error, match="NaN"):
        load_backend(ck)
    del tensors["head.1.bias"]
    save_file(tensors, str(w_path))
    with pytest.raises(Fly360Error, match="missing: head.1.bias"):
        load_backend(ck)
    w_path.unlink()
    with pytest.raises(Fly360Error, match="missing model.safetensors"):
        load_backend(ck)
    cfg_path.unlink()
    with pytest.raises(Fly360Error, match="missing config.json"):
        load_backend(ck)


# ----- data, loss and metrics -----
def test_training_batches_are_reproducible_rgbd_panoramas():
    cfg = DataConfig(height=16, width=32)
    rgb, depth = sample_batch(cfg, np.random.default_rng(5), 4)
    rgb2, depth2 = sample_batch(cfg, np.random.default_rng(5), 4)
    assert torch.equal(rgb, rgb2) and torch.equal(depth, depth2)
    assert rgb.shape == (4, 3, 16, 32) and depth.shape == (4, 16, 32)
    assert float(rgb.min()) >= 0 and float(rgb.max()) <= 1
    assert float(depth.min()) > cfg.clearance * 0.99 and float(depth.max()) <= cfg.max_range
    assert bool((depth < cfg.max_range).any())  # something is hit


def test_metrics_and_loss_closed_form():
    t = torch.tensor([[[1.0, 2.0, 4.0, 30.0], [2.0, 2.0, 2.0, 2.0]]])
    p = torch.tensor([[[1.1, 1.0, 4.0, 5.0], [2.0, 3.0, 2.0, 2.0]]])
    m = depth_metrics(p, t, max_range=30.0)  # the 30 m pixel is "nothing hit" and is left out
    assert m["absrel"] == pytest.approx((0.1 + 0.5 + 0.0 + 0.0 + 0.5 + 0.0 + 0.0) / 7)
    assert m["rmse"] == pytest.approx(math.sqrt((0.01 + 1.0 + 1.0) / 7))
    assert m["delta1"] == pytest.approx(5 / 7)
    net = PanoDepthConfig()
    terms = depth_loss(p, t, net, grad_weight=0.5)
    e = [[math.log(p[0, i, j]) - math.log(t[0, i, j]) for j in range(4)] for i in range(2)]
    l1 = sum(abs(v) for row in e for v in row) / 8
    dx = sum(abs(e[i][j] - e[i][j - 1]) for i in range(2) for j in range(4)) / 8  # j - 1 wraps: circular
    dy = sum(abs(e[1][j] - e[0][j]) for j in range(4)) / 4
    assert float(terms["log_l1"]) == pytest.approx(l1)
    assert float(terms["log_grad"]) == pytest.approx(dx + dy)
    assert float(terms["loss"]) == pytest.approx(l1 + 0.5 * (dx + dy))
    assert float(depth_loss(t, t, net, 0.5)["loss"]) == 0.0  # metric: only the true depth scores zero
    assert float(depth_loss(2 * t, t, net, 0.5)["loss"]) > 0.5  # a scaled copy is penalised


# ----- training -----
@pytest.mark.slow  # 60 iterations of the tiny network (~8 s quiet, ~15 s on 2 busy cores)
def test_short_training_lowers_validation_error(tmp_path):
    trainer = DepthTrainer(preset("tiny", iterations=60, val_every=60, seed=1), tmp_path / "run")
    rows = trainer.run(progress=False)
    start = [r for r in _log(tmp_path / "run") if r["iteration"] == "0"][0]
    end = rows[-1]
    assert float(end["val_loss"]) < 0.7 * float(start["val_loss"])
    assert float(end["val_absrel"]) < 0.85 * float(start["val_absrel"])
    assert (tmp_path / "run" / "loss.png").is_file()


def _log(run):
    import csv

    with (run / "log.csv").open() as f:
        return list(csv.DictReader(f))


def test_resume_reproduces_the_uninterrupted_run(tmp_path):
    cfg = preset("tiny", iterations=4, val_every=2)
    straight = DepthTrainer(cfg, tmp_path / "a")
    straight.run(progress=False)
    first = DepthTrainer(cfg, tmp_path / "b")
    first.run(until=2, progress=False)
    resumed = DepthTrainer(cfg, tmp_path / "b", resume=True)
    assert resumed.iteration == 2
    resumed.run(progress=False)
    for (name, a), b in zip(straight.net.state_dict().items(), resumed.net.state_dict().values(), strict=True):
        assert torch.equal(a, b), name
    rows_a, rows_b = _log(tmp_path / "a"), _log(tmp_path / "b")
    drop = ("wall_s",)
    assert [{k: v for k, v in r.items() if k not in drop} for r in rows_a] == [
        {k: v for k, v in r.items() if k not in drop} for r in rows_b
    ]


def test_train_depth_cli(tmp_path, capsys):
    run = str(tmp_path / "run")
    base = ["train-depth", "--preset", "tiny", "--out", run, "--no-progress"]
    assert main([*base, "--iterations", "2", "--seed", "3"]) == 0
    assert "validation AbsRel" in capsys.readouterr().out
    assert load_backend(run).name == "panodepth"
    assert main([*base, "--iterations", "2"]) == 2
    assert "already holds a run" in capsys.readouterr().err
    assert main(["train-depth", "--out", run, "--resume", "--seed", "4", "--no-progress"]) == 2
    assert "cannot resume" in capsys.readouterr().err
    assert main(["train-depth", "--out", run, "--resume", "--iterations", "3", "--no-progress"]) == 2
    assert main(["train-depth", "--out", str(tmp_path / "empty"), "--resume"]) == 2
    assert "no checkpoint to resume" in capsys.readouterr().err
    assert main([*base, "--iterations", "2", "--minutes", "1"]) == 2  # argparse: not both


def test_train_depth_stopped_by_sigterm_checkpoints_and_resumes(tmp_path, capsys, monkeypatch, signal_after_iteration):
    run = str(tmp_path / "run")
    signal_after_iteration(DepthTrainer, 1)
    assert main(["train-depth", "--preset", "tiny", "--out", run, "--iterations", "2", "--no-progress"]) == 143
    assert "(iteration 1" in capsys.readouterr().out
    monkeypatch.undo()
    assert main(["train-depth", "--out", run, "--resume", "--no-progress"]) == 0
    assert "(iteration 2" in capsys.readouterr().out


def test_train_depth_signal_in_the_final_iteration_completes_the_run(tmp_path, capsys, signal_after_iteration):
    signal_after_iteration(DepthTrainer, 2)
    args = ["train-depth", "--preset", "tiny", "--out", str(tmp_path / "run"), "--iterations", "2", "--no-progress"]
    assert main(args) == 0  # nothing is left to resume, so the run ends as complete
    out = capsys.readouterr().out
    assert "(iteration 2" in out and "stopped by" not in out


def test_minutes_budget_fixes_the_iteration_count(tmp_path):
    trainer = DepthTrainer(preset("tiny", minutes=0.01, val_every=0), tmp_path / "run")
    assert trainer.total is None
    trainer.run(progress=False)
    info = json.loads((tmp_path / "run" / "checkpoint" / "trainer.json").read_text())
    assert info["total"] == trainer.iteration == trainer.total >= 20  # fixed after the timed iterations
    assert DepthTrainer(trainer.cfg, tmp_path / "run", resume=True).total == trainer.total


def test_init_starts_from_a_trained_checkpoint(tmp_path):
    first = DepthTrainer(preset("tiny", iterations=2, val_every=2), tmp_path / "a")
    first.run(progress=False)
    tuned = DepthTrainer(preset("tiny", iterations=2, val_every=2, init=str(tmp_path / "a")), tmp_path / "b")
    for (k, a), b in zip(first.net.state_dict().items(), tuned.net.state_dict().values(), strict=True):
        assert torch.equal(a, b), k
    assert tuned.validate() == first.last_val  # same weights, same fixed validation panoramas
    with pytest.raises(Fly360Error, match="--init"):
        DepthTrainer(preset("tiny", init=str(tmp_path / "a"), network={"height": 16, "width": 32}), tmp_path / "c")


@pytest.mark.skipif(not (DEFAULT_WEIGHTS / "model.safetensors").is_file(), reason="no shipped weights")
def test_shipped_weights_are_trained():
    backend = load_backend()  # weights/panodepth
    rgb, depth = sample_batch(DataConfig(), np.random.default_rng(2026), 8)
    pred = backend.estimate(Panorama(rgb))
    m = depth_metrics(pred, depth, 30.0)
    fresh = depth_metrics(PanoDepthNet().eval()(rgb).detach(), depth, 30.0)
    assert m["absrel"] < 0.45 and m["delta1"] > 0.5  # validation of the shipped run: 0.25 / 0.69
    assert m["absrel"] < 0.5 * fresh["absrel"]
