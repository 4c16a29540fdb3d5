"""Task geometry: paths, launchers, the follower's target, the filming path, placement in user scenes."""

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from fly360.control import GoalTracker
from fly360.errors import Fly360Error
from fly360.scene.io import save_scene
from fly360.scene.primitives import Box, Cylinder, Plane, Scene, SceneBatch
from fly360.sim.launcher import Launcher, LaunchSettings
from fly360.tasks import TASKS, Layout, NoRoom, TaskBatch, TaskSpec, follow
from fly360.tasks import spec as spec_module
from fly360.tasks.paths import PathBatch, catmull_rom_loop, circle
from fly360.tasks.placement import FreeSpace


def test_path_arc_length_positions_and_wrap():
    square = np.array([[0, 0, 1], [2, 0, 1], [2, 2, 1], [0, 2, 1]], float)
    paths = PathBatch.from_polylines([square, square[:2]], [True, False])
    assert paths.length.tolist() == [8.0, 2.0]
    pos, tan = paths.at(torch.tensor([3.0, 3.0]))
    assert torch.allclose(pos[0], torch.tensor([2.0, 1.0, 1.0], dtype=torch.float64))  # 2 m along x, 1 m along y
    assert torch.allclose(tan[0], torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64))
    assert torch.allclose(pos[1], torch.tensor([2.0, 0.0, 1.0], dtype=torch.float64))  # open path clamps at its end
    pos_wrap, _ = paths.at(torch.tensor([8.0 + 5.0, 0.5]))
    assert torch.allclose(pos_wrap[0], torch.tensor([1.0, 2.0, 1.0], dtype=torch.float64))  # closed loop wraps


def test_catmull_rom_loop_passes_through_its_control_points():
    control = np.array([[0, 0, 2], [4, 1, 2], [5, 5, 2], [-1, 4, 2]], float)
    loop = catmull_rom_loop(control, samples_per_segment=10)
    assert np.allclose(loop[::10], control)


def _empty_batch(b: int) -> SceneBatch:
    return SceneBatch.from_scenes([Scene(ground=None) for _ in range(b)])


def test_launcher_throws_at_the_aim_point_with_the_set_speed():
    g = torch.Generator().manual_seed(3)
    s = LaunchSettings(count=4, radius=0.3, speed=5.0, distance=8.0, first=(0.0, 0.5))
    scenes, launcher = Launcher.fixed(_empty_batch(2), s, g)
    aim = torch.tensor([[1.0, 2.0, 3.0], [-4.0, 0.0, 2.0]])
    scenes, launcher = launcher.update(scenes, torch.full((2,), 1.0), aim, None)
    assert launcher.flying.all()
    c, v = launcher.centres(scenes), scenes.sphere_velocity[torch.arange(2)[:, None], launcher.slots]
    assert torch.allclose(torch.linalg.norm(c - aim[:, None], dim=-1), torch.full((2, 4), 8.0), atol=1e-4)
    assert torch.allclose(torch.linalg.norm(v, dim=-1), torch.full((2, 4), 5.0), atol=1e-4)
    # After distance / speed seconds every sphere is exactly at the aim point.
    arrived = launcher.centres(scenes.moved(8.0 / 5.0))
    assert torch.allclose(arrived, aim[:, None].expand_as(arrived), atol=1e-4)


def test_launcher_intercepts_a_moving_drone_and_relaunches():
    g = torch.Generator().manual_seed(4)
    s = LaunchSettings(count=2, radius=0.3, speed=4.0, distance=8.0, rest=(0.5, 0.5), first=(0.0, 0.1))
    scenes, launcher = Launcher.fixed(_empty_batch(1), s, g)
    p0, vel = torch.tensor([[0.0, 0.0, 2.0]]), torch.tensor([[1.0, 0.5, 0.0]])
    scenes, launcher = launcher.update(scenes, torch.tensor([0.2]), p0, vel)
    # The course passes through where the drone will be after distance / speed (first-order intercept).
    aim = p0 + vel * (8.0 / 4.0)
    start, v = launcher.centres(scenes)[0], scenes.sphere_velocity[0, launcher.slots[0]]
    along = ((aim - start) * v).sum(-1, keepdim=True) / (v * v).sum(-1, keepdim=True)
    assert (along > 0).all()
    assert torch.allclose(start + along * v, aim.expand_as(start), atol=1e-4)
    assert torch.allclose(torch.linalg.norm(v, dim=-1), torch.full((2,), 4.0), atol=1e-4)
    # The flight ends after 2 * distance / speed; the sphere is parked and relaunched after its rest.
    scenes, launcher = launcher.update(scenes, torch.tensor([0.2 + 4.01]), p0, vel)
    assert not launcher.flying.any() and (launcher.centres(scenes).abs() > 1e4).all()
    _, launcher = launcher.update(scenes, torch.tensor([0.2 + 4.6]), p0, vel)
    assert launcher.flying.all() and launcher.throws.tolist() == [[2, 2]]


def test_swept_hit_matches_dense_sampling():
    g = torch.Generator().manual_seed(0)
    s = LaunchSettings(count=1, radius=0.05, speed=6.0, first=(0.0, 0.0))
    rng = np.random.default_rng(0)
    agree = 0
    for _ in range(200):
        scenes, launcher = Launcher.fixed(_empty_batch(1), s, g)
        launcher = replace(launcher, flying=torch.ones_like(launcher.flying))
        c1 = torch.tensor(rng.uniform(-0.6, 0.6, (1, 1, 3)), dtype=torch.float32)
        w = torch.tensor(rng.normal(0, 6, (1, 1, 3)), dtype=torch.float32)
        scenes = type(scenes)(**{**scenes.__dict__, "sphere_center": c1, "sphere_velocity": w})
        p_prev, p = torch.tensor(rng.uniform(-0.3, 0.3, (1, 3)), dtype=torch.float32), torch.zeros(1, 3)
        dt = torch.tensor([1 / 15])
        got = bool(launcher.swept_hit(p_prev, p, scenes, dt, 0.15)[0])
        u = torch.linspace(0, 1, 4001)[:, None]
        drone = p_prev + u * (p - p_prev)
        ball = (c1[0, 0] - w[0, 0] * dt) + u * w[0, 0] * dt
        closest = torch.linalg.norm(drone - ball, dim=-1).min().item()
        if abs(closest - 0.2) > 1e-3:
            assert got == (closest < 0.2), (closest, got)
            agree += 1
    assert agree > 150


def test_follow_target_moves_at_the_set_speed_on_a_free_path():
    batch = TaskBatch(TaskSpec("follow", "forest", speed=3.0, duration=20.0), 2, 5)
    t = torch.arange(0, 20.0, 0.01)
    for i in range(2):
        pts = torch.stack([batch.subject(torch.full((2,), float(x)))[i] for x in t[::10]]).double()
        travelled = torch.linalg.norm(pts[1:] - pts[:-1], dim=-1).sum().item()
        assert travelled == pytest.approx(3.0 * float(t[::10][-1]), rel=0.01)
    space = FreeSpace(batch.worlds[0])
    path = batch.layouts[0].path
    assert space.segment_clear(path[:-1], path[1:], 0.79).all()
    # The drone starts at the goal, 5 m in front of the target along its first piece, in free space.
    start = batch.state.p.double()
    first = torch.tensor(np.array([lay.path[1] - lay.path[0] for lay in batch.layouts]))
    ahead = batch.subject(torch.zeros(2)).double() + 5.0 * first / torch.linalg.norm(first, dim=-1, keepdim=True)
    assert torch.allclose(start, ahead, atol=1e-4)
    assert (space.distance(batch.layouts[0].start[None]) >= 1.0).all()


def _walk_batch(monkeypatch, walk: np.ndarray, offset=None, speed: float = 2.0) -> TaskBatch:
    """A follow batch in an empty world whose target walks ``walk``."""

    def fixed_walk(space, rng, spec):
        return Layout(path=walk, closed=False, goal_speed=spec.speed, subject=None, offset=spec.offset,
                      heading_lag=follow.HEADING_LAG, kind="walk")  # fmt: skip

    monkeypatch.setitem(TASKS, "follow", replace(TASKS["follow"], layout=fixed_walk))
    monkeypatch.setattr(spec_module, "_generated", lambda env, seed, density: Scene(name="open"))
    return TaskBatch(TaskSpec("follow", "park", speed=speed, duration=30.0, offset=offset), 1, 0)


@pytest.mark.parametrize("offset", [None, (5.0, 0.0), (3.0, -1.5)])
def test_follow_goal_is_the_offset_in_the_targets_smoothed_heading_frame(monkeypatch, offset):
    speed, lag = 2.0, follow.HEADING_LAG
    fwd, left = offset or follow.OFFSET
    # Straight walk along +y: the heading is pi/2 everywhere, the goal a fixed vector ahead of the target.
    batch = _walk_batch(monkeypatch, np.array([[0.0, 0.0, 2.0], [0.0, 40.0, 2.0]]), offset, speed)
    for t in (0.0, 1.3, 7.0):
        goal = batch.goal(torch.tensor([t])).double()[0]
        assert torch.allclose(goal, torch.tensor([-left, speed * t + fwd, 2.0], dtype=torch.float64), atol=1e-5)
    # L-shaped walk: 10 m along +x, then along +y. After the corner (t = 5 s) the heading turns
    # pi/2 (1 - exp(-(s - 10) / (speed lag))) and the goal swings round the target with it.
    batch = _walk_batch(monkeypatch, np.array([[0.0, 0.0, 2.0], [10.0, 0.0, 2.0], [10.0, 30.0, 2.0]]), offset,
                        speed)  # fmt: skip
    for t in (0.0, 3.0, 5.0, 5.2, 5.6, 6.5, 9.0, 14.0):
        s = speed * t
        target = np.array([s, 0.0, 2.0]) if s <= 10 else np.array([10.0, s - 10.0, 2.0])
        h = 0.0 if s <= 10 else math.pi / 2 * (1.0 - math.exp(-(s - 10.0) / (speed * lag)))
        expected = target + [fwd * math.cos(h) - left * math.sin(h), fwd * math.sin(h) + left * math.cos(h), 0.0]
        goal = batch.goal(torch.tensor([t])).double()[0].numpy()
        assert np.allclose(goal, expected, atol=1e-4), (t, goal, expected)
        assert batch.target_heading(torch.tensor([t]))[0].item() == pytest.approx(h, abs=1e-5)
    # The corner is a short swing: a third of the turn in 0.4 s, 95% of it within 2 s.
    h = [batch.target_heading(torch.tensor([5.0 + d]))[0].item() / (math.pi / 2) for d in (0.4, 2.0)]
    assert 0.3 < h[0] < 0.8 and h[1] > 0.95


def test_follow_yaw_faces_the_target_and_throws_by_default(monkeypatch):
    spec = TaskSpec("follow", "forest", speed=1.5, duration=12.0)
    assert spec.resolved().objects == 2 and spec.resolved().offset == follow.OFFSET
    batch = TaskBatch(spec, 2, 0)
    target = batch.subject(torch.zeros(2))
    d = target - batch.state.p
    assert torch.allclose(batch.state.yaw, torch.atan2(d[:, 1], d[:, 0]), atol=1e-5)
    p = torch.tensor([[1.0, 2.0, 2.0], [-3.0, 0.5, 1.5]])
    for t in (0.0, 4.0, 9.5):
        tt = torch.full((2,), t)
        d = batch.subject(tt) - p
        assert torch.allclose(batch.yaw_command(p, tt), torch.atan2(d[:, 1], d[:, 0]), atol=1e-6)
    tracker = GoalTracker()
    while not batch.done:
        batch.advance(*tracker.act(batch.situation()))
    assert (batch.launcher.throws.sum(1) > 0).all()  # spheres thrown at the drone in every trial
    assert TaskBatch(TaskSpec("follow", "forest", objects=0, duration=1.0), 1, 0).launcher.slots.shape[1] == 0


def test_follow_start_that_is_blocked_is_refused(tmp_path):
    # A 5 m wide corridor: the walk fits, but a goal 5 m to the target's left is always in a wall or outside.
    walls = [Box((0.0, 4.5, 2.0), (30.0, 2.0, 2.0)), Box((0.0, -4.5, 2.0), (30.0, 2.0, 2.0))]
    corridor = Scene(name="corridor", boxes=walls, bounds=(-30.0, 30.0, -2.4, 2.4))
    save_scene(corridor, tmp_path / "corridor.json")
    ahead = TaskBatch(TaskSpec("follow", scene_file=str(tmp_path / "corridor.json"), duration=5.0), 1, 0)
    assert FreeSpace(corridor).distance(ahead.state.p.double().numpy())[0] >= 1.0  # 5 m ahead fits
    with pytest.raises(NoRoom, match="corridor.*no room for the follow task's start.*5 m left of the target"):
        TaskBatch(TaskSpec("follow", scene_file=str(tmp_path / "corridor.json"), offset=(0.0, 5.0)), 1, 0)


def test_follow_walk_leaves_a_boxed_in_start_from_another_free_point():
    # In this park world the first start drawn is a pocket no 4 m piece can leave (found by the Gymnasium
    # checker's unseeded reset); the walk starts from another free point instead of failing the reset.
    batch = TaskBatch(TaskSpec("follow", "park", duration=10.0), 1, 242026958)
    space, path = FreeSpace(batch.worlds[0]), batch.layouts[0].path
    assert len(path) >= 2 and space.segment_clear(path[:-1], path[1:], 0.79).all()
    assert not np.allclose(path[0], [5.36, 22.62, 2.88], atol=0.01)


def test_film_path_is_the_specified_orbit_and_yaw_faces_the_subject():
    batch = TaskBatch(TaskSpec("film", "park", duration=10.0), 3, 0)
    for i, lay in enumerate(batch.layouts):
        assert lay.closed and lay.subject is not None
        if lay.kind == "orbit":
            r = np.linalg.norm(lay.path[:, :2] - lay.subject[:2], axis=1)
            assert np.allclose(r, r[0]) and np.allclose(lay.path[:, 2], lay.path[0, 2])
            expected = circle(
                lay.subject, r[0], lay.path[0, 2], phase=math.atan2(*(lay.path[0, 1::-1] - lay.subject[1::-1]))
            )
            assert np.allclose(lay.path, expected, atol=1e-9)
        # The goal advances along the loop at 1.5 m/s.
        g0, g1 = batch.goal(torch.full((3,), 2.0))[i], batch.goal(torch.full((3,), 2.1))[i]
        assert torch.linalg.norm(g1 - g0).item() == pytest.approx(0.15, rel=0.02)
    p = torch.tensor([[0.0, 0.0, 2.0]] * 3)
    yaw = batch.yaw_command(p, torch.zeros(3))
    subj = torch.tensor(np.array([lay.subject for lay in batch.layouts]), dtype=torch.float32)
    assert torch.allclose(yaw, torch.atan2(subj[:, 1], subj[:, 0]), atol=1e-6)
    assert batch.state.yaw.shape == (3,)


def test_hover_point_is_free_and_drone_starts_there():
    batch = TaskBatch(TaskSpec("hover", "urban", duration=1.0), 3, 2)
    for i, lay in enumerate(batch.layouts):
        assert FreeSpace(batch.worlds[i]).distance(lay.path)[0] >= 1.0
        assert np.linalg.norm(lay.subject - lay.start) == pytest.approx(5.0)
    assert torch.allclose(batch.state.p, batch.goal(torch.zeros(3)))


def test_user_scene_with_room_and_without(tmp_path):
    ok = Scene(name="yard", cylinders=[Cylinder((2.0, 0.0, 1.5), 0.3, 1.5, "z")], bounds=(-8.0, 8.0, -8.0, 8.0))
    save_scene(ok, tmp_path / "yard.json")
    for task in ("hover", "follow", "film"):
        batch = TaskBatch(TaskSpec(task, scene_file=str(tmp_path / "yard.json"), duration=2.0), 2, 0)
        space = FreeSpace(batch.worlds[0])
        assert (space.distance(batch.layouts[0].path) >= 0.79).all()
    low = Scene(name="crawlspace", ceiling=Plane(1.2), boxes=[Box((0.0, 0.0, 0.5), (3.0, 3.0, 0.5))],
                bounds=(-3.0, 3.0, -3.0, 3.0))  # fmt: skip
    save_scene(low, tmp_path / "low.json")
    with pytest.raises(NoRoom, match="crawlspace.*no room for a hover point"):
        TaskBatch(TaskSpec("hover", scene_file=str(tmp_path / "low.json")), 1, 0)


@pytest.mark.parametrize(
    "spec, match",
    [(TaskSpec("circle"), "unknown task"), (TaskSpec("hover", "moon"), "unknown env"),
     (TaskSpec("hover", objects=-1), "objects"), (TaskSpec("film", speed=float("nan")), "speed"),
     (TaskSpec("hover", scene_file="/nonexistent/x.json"), "not found"),
     (TaskSpec("hover", offset=(5.0, 0.0)), "follow task only"),
     (TaskSpec("follow", offset=(float("nan"), 0.0)), "offset forward"), (TaskSpec("follow", offset=(1.0,)), "offset")],
)  # fmt: skip
def test_bad_specs_are_refused(spec, match):
    with pytest.raises(Fly360Error, match=match):
        TaskBatch(spec, 1, 0)
