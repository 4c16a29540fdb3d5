"""Benchmark: metric definitions on hand-made episodes, determinism, the references, CLI end to end."""

import json

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from fly360.bench.metrics import Z95, episode_metrics, success_interval, summarize
from fly360.bench.protocol import Setting, run
from fly360.bench.tables import read_paper, task_table
from fly360.cli import main
from fly360.runs.provenance import CPU_FLAGS
from fly360.scene.io import save_scene
from fly360.scene.primitives import Box, Plane, Scene
from fly360.tasks import TaskSpec


def _episode(hit_rows, dt=0.1):
    hit = np.array(hit_rows, bool).T  # (T, B)
    t, b = hit.shape
    z = np.zeros((t, b, 3))
    return hit, np.full((t, b), dt), z, z, z, z, np.full((t, b), 2.0)


def test_sr_and_ct_follow_the_paper_definitions():
    # Trial 0: two separate contacts, 3 steps in collision; trial 1: none; trial 2: one contact of 1 step.
    hit, dt, p, goal, v, a, clear = _episode([[0, 1, 1, 0, 1, 0], [0] * 6, [0, 0, 0, 0, 0, 1]])
    eps = episode_metrics(hit, dt, p, goal, v, a, clear, 0.15)
    assert [e["collided"] for e in eps] == [True, False, True]
    assert [e["collisions"] for e in eps] == [2, 0, 1]
    assert [e["collision_time"] for e in eps] == pytest.approx([0.3, 0.0, 0.1])
    s = summarize(eps)
    assert s["sr"] == pytest.approx(1 / 3, abs=1e-6) and s["successes"] == 1 and s["trials"] == 3
    assert s["ct"] == pytest.approx(
        (0.3 + 0.0 + 0.1) / 3, abs=1e-6
    )  # mean over all trials, collision-free ones count 0


@given(st.integers(1, 400).flatmap(lambda n: st.tuples(st.integers(0, n), st.just(n))))
def test_the_success_interval_bounds_solve_the_wilson_score_equation(k_n):
    # Each inner bound q is a rate whose score statistic (k/n - q) / sqrt(q (1 - q) / n) is exactly z: the
    # Wilson interval's definition, checked without its closed form. At 0/n and n/n the outer bound is 0 or 1.
    k, n = k_n
    low, high = success_interval(k, n)
    assert 0.0 <= low <= k / n <= high <= 1.0
    for q, inner in ((low, k > 0), (high, k < n)):
        if inner:
            assert abs(k / n - q) / np.sqrt(q * (1 - q) / n) == pytest.approx(Z95, rel=1e-9)
        else:
            assert q in (0.0, 1.0)


def test_the_success_interval_at_the_benchmark_sizes_and_bad_counts():
    assert success_interval(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)  # the textbook 5/10
    assert success_interval(40, 80) == pytest.approx((0.3930, 0.6070), abs=1e-4)  # one seed set: +-11 points
    assert success_interval(0, 10)[1] == pytest.approx(0.2775, abs=1e-4)
    s = summarize([{"collided": c, "collision_time": 0.0, "collisions": 0, "tracking_error": 0.0,
                    "min_clearance": 0.0, "mean_speed": 0.0, "jerk_rms": 0.0} for c in (False, True)])  # fmt: skip
    assert (s["sr_low"], s["sr_high"]) == pytest.approx(success_interval(1, 2), abs=1e-6)
    with pytest.raises(ValueError, match="successes <= trials"):
        success_interval(11, 10)


def test_tracking_clearance_speed_and_jerk_on_a_hand_made_trajectory():
    t = 5
    dt = np.full((t, 1), 0.5)
    p = np.zeros((t, 1, 3))
    goal = np.zeros((t, 1, 3))
    goal[:, 0, 0] = [3, 3, 3, 4, 4]  # distances 3,3,3,4,4 -> mean 3.4
    v = np.zeros((t, 1, 3))
    v[:, 0, 1] = [1, 2, 3, 2, 1]  # mean speed 1.8
    a = np.zeros((t, 1, 3))
    a[:, 0, 2] = [0, 1, 0, 0, 0]  # jerk (da/dt): 2, -2, 0, 0 -> rms sqrt(8/4)
    clear = np.array([[2.0], [0.9], [0.5], [1.0], [3.0]])
    (e,) = episode_metrics(np.zeros((t, 1), bool), dt, p, goal, v, a, clear, 0.15)
    assert e["tracking_error"] == pytest.approx(3.4)
    assert e["mean_speed"] == pytest.approx(1.8)
    assert e["jerk_rms"] == pytest.approx(np.sqrt(2.0))
    assert e["min_clearance"] == pytest.approx(0.35)
    assert e["duration"] == pytest.approx(2.5)


def test_same_seed_same_result_bit_for_bit():
    s = Setting(TaskSpec("hover", "park", objects=3, speed=5.0, duration=3.0), "oracle", trials=3, seed=11)
    a, b = run(s), run(s)
    for key in a.record:
        assert np.array_equal(a.record[key], b.record[key]), key
    assert a.episodes == b.episodes
    c = run(Setting(s.spec, "oracle", trials=3, seed=12))
    assert not np.array_equal(a.record["p"], c.record["p"])


def test_benchmark_discriminates_no_avoid_from_oracle():
    spec = TaskSpec("hover", "park", objects=3, speed=2.5, duration=25.0)
    blind = run(Setting(spec, "no-avoid", trials=4, seed=0)).summary
    oracle = run(Setting(spec, "oracle", trials=4, seed=0)).summary
    assert blind["successes"] <= 1  # thrown spheres hit a drone that ignores them
    assert oracle["successes"] >= 3 and oracle["ct"] < blind["ct"]


def test_circling_reference_flies_its_circle_round_the_goal():
    """Clean dynamics, no obstacles: after settling the drone flies the 0.6 m circle at 0.9 m/s (one step of
    latency and the thrust filter put it 2-3% outside)."""
    import torch

    from fly360.control import CircleTracker, Situation
    from fly360.sim import SimConfig, reset, step

    cfg, dt, b = SimConfig(randomize=False), 1.0 / 15.0, 3
    goal = torch.tensor([[0.0, 0.0, 2.0], [5.0, -1.0, 1.5], [-3.0, 4.0, 3.0]])
    state = reset(goal, cfg, yaw=torch.tensor([0.0, 1.0, -2.5]))
    ctrl = CircleTracker(radius=0.6, speed=0.9)
    radius, speed = [], []
    for k in range(300):
        sit = Situation(state, None, goal, torch.full((b,), 3.0), torch.full((b,), 0.2))
        u, v_hat = ctrl.act(sit)
        state = step(state, u, v_hat, None, dt, cfg)
        if k >= 150:  # 10 s in
            radius.append(torch.linalg.norm((state.p - goal)[:, :2], dim=-1))
            speed.append(torch.linalg.norm(state.v, dim=-1))
    radius, speed = torch.stack(radius), torch.stack(speed)
    assert bool(((radius > 0.57) & (radius < 0.63)).all()), (radius.min(), radius.max())  # lag: 0.615
    assert bool(((speed > 0.85) & (speed < 0.95)).all()), (speed.min(), speed.max())
    with pytest.raises(ValueError, match="positive"):
        CircleTracker(radius=0.0)


def test_circling_is_missed_more_often_than_a_drone_that_holds_still():
    """Throws aim where the drone would be if it flew straight on: turning alone makes some of them miss."""
    spec = TaskSpec("hover", "park", objects=3, speed=2.5, duration=40.0)
    still = run(Setting(spec, "no-avoid", trials=4, seed=0)).summary
    circling = run(Setting(spec, "circling", trials=4, seed=0)).summary
    assert circling["ct"] < 0.5 * still["ct"]


def test_cli_bench_writes_results_and_replay_plots(tmp_path, capsys):
    out = tmp_path / "x"
    argv = ["bench", "--method", "no-avoid", "--task", "film", "--env", "park", "--objects", "2", "--speed", "6",
            "--trials", "2", "--seed", "3", "--duration", "2", "--out", str(out), "--plot"]  # fmt: skip
    assert main(argv) == 0
    line, js = capsys.readouterr().out.strip().splitlines()[-2:]
    assert line.startswith("no-avoid film park K=2") and "SR " in line and "CT " in line
    doc = json.loads((out / "results.json").read_text())
    assert json.loads(js)["sr"] == doc["summary"]["sr"]
    assert doc["setting"]["task"] == "film" and doc["setting"]["objects"] == 2 and doc["setting"]["speed"] == 6.0
    assert doc["seeds"]["seed"] == 3 and doc["seeds"]["world_seeds"] == [3, 4]
    assert len(doc["episodes"]) == 2 and {"collision_time", "tracking_error", "min_clearance"} <= set(
        doc["episodes"][0]
    )
    assert (out / "trajectories.png").stat().st_size > 0
    assert main(["replay", str(out), "--episode", "1", "--out", str(tmp_path / "ep.gif"), "--max-frames", "3"]) == 0
    assert (tmp_path / "ep.gif").stat().st_size > 0


def test_cli_follow_offset_is_recorded_and_a_trial_plots_from_above(tmp_path, capsys):
    out = tmp_path / "f"
    argv = ["bench", "--method", "no-avoid", "--task", "follow", "--env", "forest", "--offset", "4,-1",
            "--trials", "2", "--duration", "3", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    doc = json.loads((out / "results.json").read_text())
    assert doc["setting"]["offset"] == [4.0, -1.0] and doc["setting"]["objects"] == 2
    assert doc["setting"]["label"] == "follow-forest-k2-s1.5-o4_-1"
    assert doc["layouts"][0]["offset"] == [4.0, -1.0] and doc["layouts"][0]["kind"] == "walk"
    assert "offset=4,-1 m" in doc["line"]
    made = doc["provenance"]  # where the figures came from: command, commit, date, machine
    assert made["command"] == "fly360 " + " ".join(argv)
    assert set(made) == {"command", "commit", "date_utc", "machine"} and made["date_utc"].endswith("Z")
    assert set(made["machine"]["cpu_flags"]) <= set(CPU_FLAGS) and made["machine"]["cores"] >= 1
    assert main(["replay", str(out), "--episode", "1", "--out", str(tmp_path / "top.png")]) == 0
    assert (tmp_path / "top.png").stat().st_size > 10_000
    capsys.readouterr()
    assert main(["bench", "--method", "oracle", "--task", "hover", "--offset", "5", "--out", str(tmp_path / "h")]) == 2
    assert "follow task only" in capsys.readouterr().err
    assert (
        main(["bench", "--method", "oracle", "--task", "follow", "--offset", "5,x", "--out", str(tmp_path / "h")]) == 2
    )


def test_cli_suite_runs_only_the_tasks_asked_for(tmp_path, capsys):
    argv = ["bench", "--suite", "paper", "--methods", "no-avoid", "--tasks", "follow", "--trials", "1",
            "--duration", "0.4", "--out", str(tmp_path)]  # fmt: skip
    assert main(argv) == 0
    doc = json.loads((tmp_path / "suite.json").read_text())
    assert doc["tasks"] == ["follow"] and [r["label"] for r in doc["runs"]] == [
        "follow-forest-k2-s1.5",
        "follow-forest-k2-s3",
        "follow-factory-k2-s1.5",
        "follow-factory-k2-s3",
    ]
    assert main([*argv[:5], "--tasks", "orbit", *argv[7:-1], str(tmp_path / "other")]) == 2
    assert "no orbit settings" in capsys.readouterr().err


def test_cli_suite_writes_tables_beside_the_paper(tmp_path):
    argv = ["bench", "--suite", "obstacle-size", "--methods", "no-avoid", "--trials", "1", "--duration", "0.4",
            "--out", str(tmp_path)]  # fmt: skip
    assert main(argv) == 0
    text = (tmp_path / "tables.md").read_text()
    assert "| 0.01 |" in text and "| 0.5 |" in text
    assert len(json.loads((tmp_path / "suite.json").read_text())["runs"]) == 7


def test_claim_table_averages_each_tasks_settings_beside_the_papers_mean():
    from fly360.bench.tables import claim_table

    def run(task, successes, ct, speed):
        return {"method": "fly360", "depth_noise": 0.0, "summary": {"successes": successes, "trials": 10, "ct": ct},
                "spec": {"task": task, "env": "park", "objects": 3, "speed": speed, "radius": 0.3}}  # fmt: skip

    table = claim_table({"runs": [run("hover", 4, 0.5, 2.5), run("hover", 1, 1.5, 5.0), run("film", 10, 0.0, 3.0)]})
    row = next(r for r in table.splitlines() if r.startswith("| fly360 |"))
    paper = read_paper("hover")
    fly = [r for r in paper if r["method"] == "fly360"]
    sr = sum(float(r["sr_success"]) for r in fly) / len(fly)
    ct = sum(float(r["ct_s"]) for r in fly) / len(fly)
    assert f"| 2.5 ({sr:.1f}) | 1.00 ({ct:.2f}) |" in row  # ours: (4 + 1) / 2 successes, (0.5 + 1.5) / 2 s
    assert "| - (" in row and "| 10.0 (" in row  # no follow runs of ours; film 10/10


def test_paper_table_layout_puts_our_cell_beside_the_papers():
    runs = [{"method": "fly360", "depth_noise": 0.0, "summary": {"successes": 4, "trials": 10, "ct": 0.5},
             "spec": {"task": "hover", "env": "park", "objects": 3, "speed": 2.5, "radius": 0.3}},
            {"method": "oracle", "depth_noise": 0.0, "summary": {"successes": 9, "trials": 10, "ct": 0.01},
             "spec": {"task": "hover", "env": "urban", "objects": 6, "speed": 5.0, "radius": 0.3}}]  # fmt: skip
    table = task_table({"runs": runs}, "hover").splitlines()
    paper = {(r["scene"], r["method"]) for r in read_paper("hover")}
    assert len(table) == 2 + len(paper) + 2  # header, rule, the paper's rows, our extra method in each scene
    fly = next(r for r in table if r.startswith("| park | panoramic | fly360 |"))
    assert "| 4/10 (6/10) | 0.50 (0.13) |" in fly  # ours (paper), K=3 at 2.5 m/s
    oracle = next(r for r in table if r.startswith("| urban |") and "oracle" in r)
    assert oracle.rstrip(" |").endswith("9/10 | 0.01")
    cnn = next(r for r in table if r.startswith("| park | forward | zhang2025-cnn |"))
    assert "| - (0/10) | - (3.48) |" in cnn


def test_cli_bad_input_gives_clear_errors(tmp_path, capsys):
    common = ["--trials", "1", "--duration", "0.5", "--out", str(tmp_path / "o")]
    assert main(["bench", "--method", "fly360-nope", "--task", "hover", *common]) == 2
    assert "unknown method 'fly360-nope'" in capsys.readouterr().err
    assert main(["bench", "--method", "fly360", "--checkpoint", str(tmp_path / "none"), *common]) == 2
    assert "no such folder" in capsys.readouterr().err
    assert main(["bench", "--method", "oracle", "--task", "orbit", *common]) == 2
    assert "invalid choice: 'orbit'" in capsys.readouterr().err
    assert main(["bench", "--method", "oracle", "--env", "mars", *common]) == 2
    assert "invalid choice: 'mars'" in capsys.readouterr().err
    box = Scene(name="solid", ceiling=Plane(2.0), boxes=[Box((0.0, 0.0, 1.0), (5.0, 5.0, 1.0))],
                bounds=(-5.0, 5.0, -5.0, 5.0))  # fmt: skip
    save_scene(box, tmp_path / "solid.json")
    assert main(["bench", "--method", "oracle", "--scene", str(tmp_path / "solid.json"), *common]) == 2
    assert "no room" in capsys.readouterr().err
    assert main(["replay", str(tmp_path), "--out", str(tmp_path / "v.mp4")]) == 2
    assert "not a benchmark run directory" in capsys.readouterr().err


def test_depth_noise_has_the_papers_scale():
    import torch

    from fly360.bench.methods import DepthNoise

    class Inner:
        def perceive(self, situation):
            d = torch.full((2, 1, 64, 128), 10.0)
            d[1] = 4.0
            return d

        def act(self, situation, depth):
            self.seen = depth
            return None

    inner = Inner()
    DepthNoise(inner, 0.1, torch.Generator().manual_seed(0)).act(None)
    noise = inner.seen - inner.perceive(None)
    assert noise[0].std().item() == pytest.approx(1.0, rel=0.05)  # gamma * mean depth = 0.1 * 10
    assert noise[1].std().item() == pytest.approx(0.4, rel=0.05)
    assert abs(noise.mean().item()) < 0.02


def test_cli_runs_a_policy_checkpoint(tmp_path, capsys):
    from fly360.policies import build, save

    save(build("fly360"), tmp_path / "fly360")
    out = tmp_path / "run"
    argv = ["bench", "--method", "fly360", "--checkpoint", str(tmp_path / "fly360"), "--task", "hover",
            "--trials", "2", "--duration", "0.2", "--depth-noise", "0.05", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    doc = json.loads((out / "results.json").read_text())
    assert doc["setting"]["method"] == "fly360" and doc["setting"]["depth_noise"] == 0.05
    assert doc["setting"]["steps"] == 3 and len(doc["episodes"]) == 2


def test_suite_finds_checkpoints_and_refuses_unknown_methods(tmp_path):
    from fly360.bench.suites import find_checkpoints, run_suite
    from fly360.errors import Fly360Error
    from fly360.policies import build, save

    save(build("fly360"), tmp_path / "fly360-free-yaw")
    (tmp_path / "notes").mkdir()
    (tmp_path / "panodepth").mkdir()  # a depth-network checkpoint shares the layout: not a method
    (tmp_path / "panodepth" / "config.json").write_text('{"format": "fly360-panodepth"}')
    assert find_checkpoints(tmp_path) == {"fly360-free-yaw": str(tmp_path / "fly360-free-yaw")}
    with pytest.raises(Fly360Error, match="no checkpoint"):
        run_suite("paper", tmp_path / "out", checkpoints=tmp_path, methods=["cube6"])
    with pytest.raises(Fly360Error, match="unknown suite"):
        run_suite("tour", tmp_path / "out")
    with pytest.raises(Fly360Error, match="not a directory"):
        find_checkpoints(tmp_path / "missing")


def test_robustness_table_puts_the_papers_fly360_beside_ours():
    from fly360.bench.tables import robustness_table

    spec = {"task": "hover", "env": "park", "objects": 6, "speed": 2.5, "radius": 0.3}
    runs = [{"method": "fly360", "depth_noise": 0.1, "summary": {"successes": 3, "trials": 10, "ct": 0.7},
             "spec": spec},
            {"method": "oracle", "depth_noise": 0.0, "summary": {"successes": 9, "trials": 10, "ct": 0.01},
             "spec": spec}]  # fmt: skip
    lines = robustness_table({"runs": runs}).splitlines()
    fly = next(r for r in lines if r.startswith("| fly360 | 0.1 |"))
    assert "| 3/10 (2/10) | 0.70 (1.01) |" in fly  # hover park at gamma 0.1: ours (paper)
    assert [r for r in lines if r.startswith("| oracle |")] == [
        "| oracle | 0 | - | - | 9/10 | 0.01 | - | - |"
    ]  # a depth-blind reference has rows only where it ran
    assert sum(r.startswith("| paper: Fly360 |") for r in lines) == 4


def test_fast_policy_path_is_recorded_and_flies_like_the_exact_network(tmp_path):
    import numpy as np

    from fly360.policies import build, save

    save(build("fly360"), tmp_path / "fly360")
    common = ["bench", "--method", "fly360", "--checkpoint", str(tmp_path / "fly360"), "--task", "hover",
              "--trials", "2", "--duration", "0.5"]  # fmt: skip
    assert main([*common, "--out", str(tmp_path / "fast")]) == 0
    assert main([*common, "--exact-policy", "--out", str(tmp_path / "exact")]) == 0
    fast = json.loads((tmp_path / "fast" / "results.json").read_text())
    exact = json.loads((tmp_path / "exact" / "results.json").read_text())
    assert fast["setting"]["fast_policy"] is True and exact["setting"]["fast_policy"] is False
    p_fast = np.load(tmp_path / "fast" / "episodes.npz")["p"]
    p_exact = np.load(tmp_path / "exact" / "episodes.npz")["p"]
    assert np.abs(p_fast - p_exact).max() < 1e-2


def test_the_benchmark_flies_the_same_trials_whether_or_not_the_cpu_has_bf16(tmp_path, monkeypatch):
    # The fast path would pick bf16 convolutions on an AVX512-BF16 CPU, and chaotic trials would then differ by
    # host; the benchmark pins them to fp32, so what the CPU claims must not change a single position.
    import fly360.policies.inference as inference
    from fly360.policies import build, save

    save(build("fly360"), tmp_path / "fly360")
    setting = Setting(TaskSpec("hover", "park", objects=2), "fly360", str(tmp_path / "fly360"), trials=2)
    flown = []
    for has_bf16 in (False, True):
        monkeypatch.setattr(inference, "bf16_supported", lambda has=has_bf16: has)
        flown.append(run(setting, duration=1.0).record["p"])
    assert np.array_equal(*flown)


def _load_bench_script(name: str, folder: str = "benchmarks"):
    import importlib.util
    import sys
    from pathlib import Path

    path = Path(__file__).parents[1] / folder / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"{folder}_{name}", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def test_contact_geometry_tells_fleeing_from_sideways_contacts():
    geometry = _load_bench_script("contact_geometry")
    t, dt = 20, 1.0 / 15.0
    time = np.arange(t)[:, None] * dt
    p = np.zeros((t, 2, 3))
    v = np.zeros((t, 2, 3))
    p[:, 0, 0], v[:, 0, 0] = 2.0 * time[:, 0], 2.0  # trial 0 flees along +x at 2 m/s ...
    p[:, 1, 1], v[:, 1, 1] = 1.0 * time[:, 0], 1.0  # trial 1 steps sideways (+y) at 1 m/s
    spheres = np.zeros((t, 2, 2, 3))
    spheres[:, :, 0, 0] = -1.0 + 2.5 * time  # ... from a sphere flying +x at 2.5 m/s; the other one far away
    spheres[:, :, 1] = [30.0, 30.0, 30.0]
    hit = np.zeros((t, 2), bool)
    hit[10:13, 0] = True  # one contact of three steps, then a second one
    hit[15:17, 0] = True
    hit[5, 1] = True
    record = {"hit": hit, "p": p, "v": v, "goal": np.zeros((t, 2, 3)), "obstacles": spheres}
    rows = geometry.contacts(type("Result", (), {"record": record})())
    assert [(r["trial"], round(r["t"] * 15)) for r in rows] == [(1, 5), (0, 10), (0, 15)]
    assert [r["along"] for r in rows] == pytest.approx([0.0, 2.0, 2.0], abs=1e-6)
    assert rows[1]["sphere_speed"] == pytest.approx(2.5)
    shares = geometry.shares(rows)
    assert shares["fleeing_share"] == pytest.approx(2 / 3, abs=1e-3)
    assert shares["sideways_share"] == pytest.approx(1 / 3, abs=1e-3)


def test_contact_geometry_counts_throws_by_speed_at_throw_and_elevation():
    geometry = _load_bench_script("contact_geometry")
    t, rate = 60, 15.0
    time = np.arange(t) / rate
    p, v = np.zeros((t, 2, 3)), np.zeros((t, 2, 3))
    v[:, 1, 1] = 0.8  # trial 1 drifts along +y (its position is not what is tested)
    spheres = np.full((t, 2, 1, 3), 1.0e5)
    flight = slice(5, 45)  # thrown at step 5, parked again at step 45
    fly = time[flight] - time[5]
    spheres[flight, 0, 0] = np.stack([4.0 - 2.5 * fly, 0 * fly, 0 * fly], -1)  # level, through trial 0's drone
    elevation = np.radians(30.0)  # trial 1: from 30 degrees up, passing 1 m to the side
    spheres[flight, 1, 0] = np.stack([np.cos(elevation) * (4 - 2.5 * fly), np.ones_like(fly),
                                      np.sin(elevation) * (4 - 2.5 * fly)], -1)  # fmt: skip
    spheres[50:, 0, 0] = [3.0, 0.0, 0.0]  # thrown again at step 50, still in flight at the end: left out
    hit = np.zeros((t, 2), bool)
    hit[20:23, 0] = True  # trial 0 in collision as its sphere passes
    hit[52, 1] = True  # trial 1 hit by something after its sphere has been parked: not the throw's
    rows = geometry.throws({"p": p, "v": v, "obstacles": spheres, "hit": hit})
    assert [(r["trial"], round(r["t"] * rate)) for r in rows] == [(0, 5), (1, 5)]
    assert [r["hit"] for r in rows] == [True, False]
    assert rows[1]["closest"] == pytest.approx(1.0, abs=1e-6)
    assert [r["elevation"] for r in rows] == pytest.approx([0.0, 30.0 * 4 / np.hypot(4, 1)], abs=2.0)
    assert [r["speed_at_throw"] for r in rows] == pytest.approx([0.0, 0.8])
    rates = geometry.throw_rates(rows)
    assert rates["throws"] == 2 and rates["throw_hit_rate"] == pytest.approx(0.5)
    assert rates["by_speed_at_throw"] == {"0-0.25": [1, 1.0], "0.5-1": [1, 0.0]}
    assert rates["by_elevation"] == {"-90-5": [1, 1.0], "25-90": [1, 0.0]}


def test_contact_geometry_pools_the_run_figures_over_seeds():
    from fly360.bench.metrics import success_interval

    geometry = _load_bench_script("contact_geometry")

    def trial(collided: bool, collision_time: float, tracking_error: float, mean_speed: float) -> dict:
        return {"collided": collided, "collision_time": collision_time, "collisions": int(collided),
                "tracking_error": tracking_error, "min_clearance": 0.5, "mean_speed": mean_speed,
                "jerk_rms": 1.0}  # fmt: skip

    seed_0 = [trial(True, 0.3, 1.0, 0.5), trial(False, 0.0, 1.0, 0.5)]  # CT 0.15 s, 1.0 m, 0.5 m/s
    seed_1 = [trial(True, 0.2, 2.0, 1.5), trial(True, 0.4, 2.0, 1.5), trial(False, 0.0, 2.0, 1.5),
              trial(False, 0.0, 2.0, 1.5)]  # fmt: skip
    figures = geometry.pooled_figures(seed_0 + seed_1)
    # every trial weighs the same, whichever seed it came from (the mean of the two seeds' tracking errors would
    # be 1.5 m): 3 of 6 trials hit, CT (0.3 + 0.2 + 0.4) / 6
    assert figures["successes"] == 3 and figures["trials"] == 6
    assert figures["sr_interval95"] == [round(x, 3) for x in success_interval(3, 6)]
    assert figures["ct_mean"] == pytest.approx(0.15)
    assert figures["tracking_error_mean"] == pytest.approx(10 / 6, abs=1e-4)
    assert figures["mean_speed_mean"] == pytest.approx(7 / 6, abs=1e-4)


def test_single_throw_test_hovers_at_the_benchmark_hover_points_of_an_env():
    import torch

    from fly360.control import GoalTracker
    from fly360.tasks.episode import TaskBatch

    dodge = _load_bench_script("dodge_directions")
    open_worlds, open_starts = dodge.hover_worlds(None, 0, 3)
    assert not any(w.spheres or w.boxes or w.cylinders for w in open_worlds)
    assert torch.equal(open_starts, torch.tensor([[0.0, 0.0, 1.5]] * 3))
    worlds, starts = dodge.hover_worlds("park", 2, 12)
    bench = TaskBatch(TaskSpec("hover", env="park", objects=0), 10, 2)
    assert worlds[3] is bench.worlds[3] and worlds[11] is bench.worlds[1]  # trial worlds in turn
    assert torch.allclose(starts[11], torch.tensor(bench.layouts[1].start, dtype=torch.float32))
    # a drone that does not react is hit by every throw there too; the benchmark's gusts push it about
    still = dodge.fly(GoalTracker(), 1, 2.5, 8.0, 0, env="park", world_seed=2)
    assert bool(still.hit.all()) and bool((still.closest < dodge.HIT).all())
    pushed = dodge.fly(GoalTracker(), 1, 2.5, 8.0, 0, env="park", world_seed=2, randomize=True)
    assert still.mean_speed < 0.05 < pushed.mean_speed


def test_single_throw_test_splits_low_from_high_throws_and_hits_from_misses():
    import math

    import torch

    dodge = _load_bench_script("dodge_directions")
    worlds, starts = dodge.hover_worlds("train", 1, 12)
    assert [w.name[:10] for w in worlds[:2]] == ["train-0010", "train-0011"] and worlds[10] is worlds[0]
    assert torch.equal(starts[10], starts[0]) and torch.allclose(starts[0], torch.tensor(worlds[0].spawn_points[0]))
    flights = dodge.Flights(
        grid=torch.tensor([0.0, 180.0]),
        hit=torch.tensor([True, False, False, False]),
        closest=torch.tensor([0.2, 1.0, 1.2, 0.9]),
        elevation=torch.tensor([math.radians(5), math.radians(8), math.radians(20), math.radians(25)]),
        sidestep=torch.tensor([[0.1, 0.3], [0.9, 0.0], [0.7, 0.4], [0.8, 0.5]]),
        mean_speed=0.5, max_offset=1.0,
    )  # fmt: skip
    parts = dodge.split(flights)
    assert parts["low throws"] == {"throws": 2, "hit_rate": 0.5}
    assert parts["high throws"] == {"throws": 2, "hit_rate": 0.0}
    assert parts["hits"] == {"horizontal_m": 0.1, "vertical_m": 0.3}
    assert parts["misses"]["horizontal_m"] == 0.8  # median of 0.9, 0.7, 0.8
    assert flights.by_azimuth(flights.hit).tolist() == [0.5, 0.0]
    none_hit = dodge.split(dodge.Flights(**{**flights.__dict__, "hit": torch.zeros(4, dtype=torch.bool)}))
    assert none_hit["hits"] == {"horizontal_m": None, "vertical_m": None}


def test_publishing_one_methods_new_runs_over_published_results_replaces_only_its_rows(tmp_path, monkeypatch) -> None:
    """``scripts/publish_results.py`` takes a folder it published as a source, so one method's new suite run
    replaces that method's rows (tables, suite.json, per-run JSON) and keeps the other methods' as they were."""
    import json
    import shutil
    import sys
    from pathlib import Path

    publish = _load_bench_script("publish_results", "scripts")
    published = Path(__file__).parents[1] / "docs" / "results" / "obstacle-size"
    pub = tmp_path / "pub"
    shutil.copytree(published, pub)
    suite = json.loads((pub / "suite.json").read_text())
    new_row = next(r for r in suite["runs"] if r["method"] == "fly360")
    label = new_row["label"]
    new_row = {**new_row, "summary": {**new_row["summary"], "successes": 7, "sr": 0.7}}
    raw = tmp_path / "raw"
    (raw / "fly360" / label).mkdir(parents=True)
    (raw / "suite.json").write_text(json.dumps({**suite, "methods": ["fly360"], "runs": [new_row]}))
    episode = json.loads((pub / "fly360" / f"{label}.json").read_text())
    (raw / "fly360" / label / "results.json").write_text(json.dumps({**episode, "marker": "new"}))

    monkeypatch.setattr(sys, "argv", ["publish_results.py", "obstacle-size", str(pub), str(raw), "--out", str(pub)])
    publish.main()

    merged = json.loads((pub / "suite.json").read_text())
    assert len(merged["runs"]) == len(suite["runs"])
    rows = {(r["method"], r["label"]): r for r in merged["runs"]}
    assert rows[("fly360", label)]["summary"]["successes"] == 7
    untouched = [r for r in suite["runs"] if (r["method"], r["label"]) != ("fly360", label)]
    assert all(rows[(r["method"], r["label"])] == r for r in untouched)
    assert json.loads((pub / "fly360" / f"{label}.json").read_text())["marker"] == "new"
    for method in ("no-avoid", "oracle"):
        for path in (published / method).glob("*.json"):
            assert (pub / method / path.name).read_bytes() == path.read_bytes()
    assert (pub / "tables.md").read_text() != (published / "tables.md").read_text()  # the 7/10 shows


def test_publishing_drops_settings_the_suite_no_longer_has(tmp_path, monkeypatch, capsys) -> None:
    import shutil
    import sys
    from pathlib import Path

    publish = _load_bench_script("publish_results", "scripts")
    pub = tmp_path / "pub"
    shutil.copytree(Path(__file__).parents[1] / "docs" / "results" / "obstacle-size", pub)
    suite = json.loads((pub / "suite.json").read_text())
    row = next(r for r in suite["runs"] if r["method"] == "oracle")
    stale = {**row, "label": "hover-park-k6-s5-r0.7"}
    (pub / "suite.json").write_text(json.dumps({**suite, "runs": [*suite["runs"], stale]}))
    shutil.copyfile(pub / "oracle" / f"{row['label']}.json", pub / "oracle" / "hover-park-k6-s5-r0.7.json")
    monkeypatch.setattr(sys, "argv", ["publish_results.py", "obstacle-size", str(pub), "--out", str(pub)])
    publish.main()
    assert "dropped oracle hover-park-k6-s5-r0.7" in capsys.readouterr().out
    merged = json.loads((pub / "suite.json").read_text())
    assert len(merged["runs"]) == len(suite["runs"]) and not (pub / "oracle" / "hover-park-k6-s5-r0.7.json").exists()


def test_train_step_bench_times_both_sphereconv_paths_and_restores_the_csr_one():
    from fly360 import spherical as sphereconv

    before = sphereconv._use_sparse
    paths = _load_bench_script("train_step").sphereconv_paths(repeats=1, steps=2)
    assert sphereconv._use_sparse is before
    assert set(paths["ms_per_step"]) == {"gather", "csr"} and paths["csr_speedup"] > 0


def test_train_step_timers_count_a_nested_timed_call_for_the_outer_part_only():
    import time

    timers = _load_bench_script("train_step").Timers()
    inner = timers.wrap("inner", lambda: time.sleep(0.05))
    outer = timers.wrap("outer", lambda: (time.sleep(0.05), inner()))
    outer()
    inner()  # counted twice, inner would hold at least 0.1 s
    assert timers.total["outer"] >= 0.1 and 0.05 <= timers.total["inner"] < 0.1


def test_train_step_bench_splits_an_iteration_into_parts_that_add_up_and_restores_what_it_timed():
    bench = _load_bench_script("train_step")
    patched = [(o, a) for o, a, _ in (*bench.INPUT_PARTS, *bench.SIM_PARTS)]
    before = [o.__dict__[a] for o, a in patched]
    r = bench.measure("tiny", 1)
    assert r["preset"] == "tiny" and [o.__dict__[a] for o, a in patched] == before
    shares = r["shares"]
    sim = r["sim_parts"]  # the split of sim_and_losses: every part ran (a timed part appears only once called),
    assert {part for _, _, part in bench.SIM_PARTS} | {"other"} == set(sim)
    assert all(v >= 0 for v in sim.values())  # and none was counted twice or inside another (a negative remainder)
    assert 0 < r["sim_backward_share"] < shares["network_backward"]  # the dynamics' and losses' nodes, not all
    assert r["sim_render_loss_share_with_backward"] == pytest.approx(
        r["sim_render_loss_share"] + r["sim_backward_share"], abs=1e-3
    )
    parts = {"episodes", "render", "encode_depth", "network_forward", "network_backward", "sim_and_losses"}
    assert parts <= set(shares)
    assert all(v > 0 for k, v in shares.items() if k != "optimizer")
    assert sum(shares.values()) == pytest.approx(1.0, abs=1e-3)
    inputs = shares["episodes"] + shares["render"] + shares["encode_depth"]
    assert r["sim_render_loss_share"] == pytest.approx(inputs + shares["sim_and_losses"], abs=1e-3)
    assert r["input_only_share"] == pytest.approx(inputs / (1 - shares["sim_and_losses"]), abs=1e-3)
    assert inputs < r["input_only_share"] < r["sim_render_loss_share"]


def test_the_share_of_thrown_obstacles_that_hit_separates_methods() -> None:
    from fly360.bench.tables import hit_share_table

    spec = TaskSpec("hover", "park", None, 3, 5.0, 0.3, 12.0)
    blind = run(Setting(spec, "no-avoid", None, 3, 0))
    oracle = run(Setting(spec, "oracle", None, 3, 0))
    for result in (blind, oracle):
        s = result.summary
        assert s["throws"] == sum(result.batch.launcher.throws.sum(1).tolist()) > 0
        for ep in result.episodes:  # a throw that hits is a collision; each throw counts once
            assert 0 <= ep["throws_hit"] <= ep["throws"] and (ep["throws_hit"] > 0) <= ep["collided"]
    assert blind.summary["throws_hit"] > oracle.summary["throws_hit"]
    assert blind.summary["hit_share"] == blind.summary["throws_hit"] / blind.summary["throws"]
    doc = {"runs": [{"method": m, "label": "hover-park-k3-s5", "depth_noise": 0.0, "spec": spec.resolved().to_dict(),
                     "summary": r.summary} for m, r in (("no-avoid", blind), ("oracle", oracle))]}  # fmt: skip
    table = hit_share_table(doc, "hover")
    assert f"({blind.summary['throws_hit']}/{blind.summary['throws']})" in table and "| oracle |" in table
