"""Renderer: closed-form distances per primitive, conventions, CPU rasteriser vs torch brute force, RGB, CLI."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from fly360.cameras import cube_rig, dual_fisheye_rig, erp_rig, fisheye4_rig, make_rig, pinhole_rig
from fly360.errors import Fly360Error
from fly360.geometry import rpy_to_matrix
from fly360.render import render
from fly360.scene.primitives import Box, Cylinder, Plane, Scene, SceneBatch, Sphere

BACKENDS = ("cpu", "torch")
EYE = torch.eye(3)[None]


def one(scene: Scene, rig, pos=(0.0, 0.0, 0.0), rot=None, max_range=50.0, backend="cpu", rgb=False):
    rot = EYE if rot is None else rot
    res = render(SceneBatch.from_scenes([scene]), rig, torch.tensor([pos], dtype=torch.float32), rot, max_range,
                 rgb=rgb, backend=backend)  # fmt: skip
    return res if rgb else res.depth[0].numpy()


def rays(rig) -> np.ndarray:
    return rig.directions(torch.float64).numpy()


def empty(**kw) -> Scene:
    return Scene(ground=None, **kw)


def random_scene(rng: np.random.Generator, n: int = 100, ceiling: bool = False, extent: float = 20.0) -> Scene:
    sp, cy, bx = [], [], []
    for _ in range(n):
        c = tuple(float(v) for v in rng.uniform([-extent, -extent, -1], [extent, extent, 6]))
        kind = rng.integers(3)
        if kind == 0:
            sp.append(Sphere(c, float(rng.uniform(0.1, 2.0))))
        elif kind == 1:
            cy.append(Cylinder(c, float(rng.uniform(0.05, 1.0)), float(rng.uniform(0.2, 4.0)), "xyz"[rng.integers(3)]))
        else:
            bx.append(Box(c, tuple(float(v) for v in rng.uniform(0.1, 3.0, 3)), float(rng.uniform(-3, 3))))
    ground = Plane(float(rng.uniform(-0.5, 0.5)))
    return Scene(ground=ground, ceiling=Plane(7.0) if ceiling else None, spheres=sp, cylinders=cy, boxes=bx)


# --- closed-form distances ------------------------------------------------------------------------


def ray_sphere(d: np.ndarray, c: np.ndarray, r: float, miss: float) -> np.ndarray:
    b = d @ c
    disc = b * b - (c @ c - r * r)
    t = b - np.sqrt(np.maximum(disc, 0))
    return np.where((disc >= 0) & (t > 0), t, miss)


@pytest.mark.parametrize("backend", BACKENDS)
def test_sphere_matches_closed_form_in_every_pixel(backend: str) -> None:
    rig = erp_rig(32, 64)
    c = np.array([8.0, 2.0, 1.0])
    got = one(empty(spheres=[Sphere(tuple(c), 2.0)]), rig, backend=backend)[0]
    want = ray_sphere(rays(rig)[0], c, 2.0, 50.0)
    assert (want < 50).sum() > 20
    np.testing.assert_allclose(got, want, atol=1e-4)


@pytest.mark.parametrize("backend", BACKENDS)
def test_ground_and_ceiling_distance(backend: str) -> None:
    rig = erp_rig(32, 64)
    lat = math.pi / 2 - math.pi * (np.arange(32) + 0.5) / 32
    got = one(Scene(ground=Plane(-0.5), ceiling=Plane(3.0)), rig, pos=(1.0, 2.0, 1.0), max_range=1e3, backend=backend)
    want = np.where(lat < 0, 1.5 / np.sin(-np.minimum(lat, -1e-9)), 2.0 / np.sin(np.maximum(lat, 1e-9)))
    np.testing.assert_allclose(got[0], np.broadcast_to(want[:, None], (32, 64)), rtol=1e-5)
    # without a ceiling the upper half sees nothing: max range
    got = one(Scene(ground=Plane(-0.5)), rig, pos=(1.0, 2.0, 1.0), max_range=20.0, backend=backend)[0]
    assert (
        np.all(got[:16] == 20.0) and np.all(got[16:] <= 20.0) and got[-1, 0] == pytest.approx(1.5 / math.sin(-lat[-1]))
    )


@pytest.mark.parametrize("backend", BACKENDS)
def test_box_face_and_rotated_box_edge(backend: str) -> None:
    rig = pinhole_rig(41, 41, 60.0)  # odd size: the centre pixel looks exactly along +x
    d = rays(rig)[0]
    got = one(empty(boxes=[Box((5.0, 0.0, 0.0), (1.0, 2.0, 2.0))]), rig, backend=backend)[0]
    hits_face = np.all(np.abs(d[..., 1:] / d[..., :1] * 4.0) <= 2.0, axis=-1)
    np.testing.assert_allclose(got[hits_face], 4.0, atol=1e-5)  # planar depth of a face at x = 4
    assert np.all(got[~hits_face] > 4.0)
    # yaw 90 degrees swaps the half extents; yaw 45 degrees puts a vertical edge straight ahead
    swapped = one(empty(boxes=[Box((5.0, 0.0, 0.0), (2.0, 1.0, 2.0), math.pi / 2)]), rig, backend=backend)[0]
    np.testing.assert_allclose(swapped, got, atol=1e-4)
    edge = one(empty(boxes=[Box((5.0, 0.0, 0.0), (1.0, 1.0, 1.0), math.pi / 4)]), rig, backend=backend)[0]
    assert edge[20, 20] == pytest.approx(5.0 - math.sqrt(2.0), abs=1e-5)


@pytest.mark.parametrize("backend", BACKENDS)
def test_cylinder_side_and_cap(backend: str) -> None:
    rig = pinhole_rig(41, 41, 60.0)
    d = rays(rig)[0]
    side = one(empty(cylinders=[Cylinder((6.0, 0.0, 0.0), 1.0, 5.0, "z")]), rig, backend=backend)[0]
    assert side[20, 20] == pytest.approx(5.0, abs=1e-5)
    # side wall: solve the circle x^2 + y^2 in the plane; planar depth is the x of the hit
    dx, dy = d[..., 0], d[..., 1]
    a, b, c = dx**2 + dy**2, -2 * 6.0 * dx, 36.0 - 1.0
    t = (-b - np.sqrt(np.maximum(b * b - 4 * a * c, 0))) / (2 * a)
    ok = (b * b - 4 * a * c > 0) & (np.abs(t * d[..., 2]) <= 5.0)
    np.testing.assert_allclose(side[ok], (t * dx)[ok], atol=1e-4)
    cap = one(empty(cylinders=[Cylinder((6.0, 0.0, 0.0), 1.0, 2.0, "x")]), rig, backend=backend)[0]
    on_cap = np.hypot(d[..., 1], d[..., 2]) / dx * 4.0 <= 1.0
    assert on_cap.sum() > 20
    np.testing.assert_allclose(cap[on_cap], 4.0, atol=1e-5)  # the cap disc at x = 4
    ycyl = one(empty(cylinders=[Cylinder((6.0, 0.0, 0.0), 1.0, 3.0, "y")]), rig, backend=backend)[0]
    assert ycyl[20, 20] == pytest.approx(5.0, abs=1e-5)


@pytest.mark.parametrize("backend", BACKENDS)
def test_camera_inside_a_solid_sees_zero(backend: str) -> None:
    rig = erp_rig(8, 16)
    inside = [
        empty(spheres=[Sphere((0.2, 0.0, 0.0), 1.0)]),
        empty(cylinders=[Cylinder((0.0, 0.3, 0.0), 0.5, 1.0, "y")]),
        empty(boxes=[Box((0.0, 0.0, 0.0), (0.5, 0.5, 0.5), 0.7)]),
        Scene(ground=Plane(1.0)),
        Scene(ground=None, ceiling=Plane(-1.0)),
    ]
    for scene in inside:
        assert np.all(one(scene, rig, backend=backend) == 0.0)


@pytest.mark.parametrize("backend", BACKENDS)
def test_max_range_misses(backend: str) -> None:
    rig = erp_rig(16, 32)
    far = one(empty(spheres=[Sphere((40.0, 0.0, 0.0), 3.0)]), rig, max_range=30.0, backend=backend)
    assert np.all(far == 30.0)
    # a ball straddling the max range: hits nearer than 30 m are kept, farther ones read 30
    rig = erp_rig(32, 64)
    near = one(empty(spheres=[Sphere((36.0, 0.0, 0.0), 8.0)]), rig, max_range=30.0, backend=backend)[0]
    exact = ray_sphere(rays(rig)[0], np.array([36.0, 0.0, 0.0]), 8.0, 1e9)
    assert ((exact > 30.0) & (exact < 1e9)).any() and (exact < 30.0).any()
    np.testing.assert_allclose(near, np.minimum(exact, 30.0), atol=1e-4)


# --- conventions ------------------------------------------------------------------------------------


def test_planar_depth_for_pinhole_radial_for_erp() -> None:
    wall = empty(boxes=[Box((10.0, 0.0, 0.0), (6.0, 30.0, 30.0))])  # its near face is the plane x = 4
    pin = one(wall, pinhole_rig(15, 21, 90.0))[0]
    np.testing.assert_allclose(pin, 4.0, atol=1e-5)  # planar: constant on a fronto-parallel plane
    erp = erp_rig(32, 64)
    d = rays(erp)[0]
    got = one(wall, erp)[0]
    front = d[..., 0] > 0.3
    np.testing.assert_allclose(got[front], 4.0 / d[..., 0][front], rtol=1e-5)  # radial


def test_cube_faces_order_and_planar_depth() -> None:
    # a closed room 4 m from the camera on every side, plus a marker ball in front of each face
    walls = [Box((s * 5.0 * (k == 0), s * 5.0 * (k == 1), s * 5.0 * (k == 2)), tuple(1.0 if j == k else 6.0
             for j in range(3))) for k in range(3) for s in (-1.0, 1.0)]  # fmt: skip
    room = empty(boxes=walls)
    rig = cube_rig(16)
    got = one(room, rig)
    np.testing.assert_allclose(got, 4.0, atol=1e-4)  # planar depth 4 on every face, corners included
    axes = [(1, 0, 0), (0, -1, 0), (-1, 0, 0), (0, 1, 0), (0, 0, 1), (0, 0, -1)]  # front right back left up down
    balls = [Sphere(tuple((1.0 + 0.4 * k) * a for a in axis), 0.3) for k, axis in enumerate(axes)]
    got = one(empty(boxes=walls, spheres=balls), rig)
    d = rays(rig)
    for k, axis in enumerate(axes):  # face k sees ball k in its middle pixels (planar = radial * cos)
        want = ray_sphere(d[k], np.array(balls[k].center), 0.3, np.nan) * (d[k] @ np.array(axis, float))
        np.testing.assert_allclose(got[k, 7:9, 7:9], want[7:9, 7:9], atol=1e-4)


@pytest.mark.parametrize("rig", [dual_fisheye_rig(24), fisheye4_rig(20)], ids=lambda r: r.name)
def test_fisheye_outside_circle_is_zero(rig) -> None:
    got = one(random_scene(np.random.default_rng(5), 30), rig, pos=(0.0, 0.0, 1.0))
    valid = rig.valid_mask().numpy()
    assert (~valid).any()
    assert np.all(got[~valid] == 0.0) and np.all(got[valid] > 0.0)


def test_padding_entries_are_ignored() -> None:
    rng = np.random.default_rng(2)
    small, big = random_scene(rng, 5), random_scene(rng, 60)
    rig = erp_rig(16, 32)
    pos = torch.tensor([[0.0, 0.0, 1.0]] * 2)
    both = render(SceneBatch.from_scenes([small, big]), rig, pos, EYE.expand(2, 3, 3), 30.0).depth
    alone = render(SceneBatch.from_scenes([small]), rig, pos[:1], EYE, 30.0).depth
    torch.testing.assert_close(both[:1], alone)


# --- camera attitude ------------------------------------------------------------------------------


def test_pitch_down_looks_at_the_ground() -> None:
    rig = pinhole_rig(11, 11, 40.0)
    rot = rpy_to_matrix(torch.tensor([[0.0, math.pi / 2, 0.0]]))  # positive pitch turns the nose to -z
    got = one(Scene(ground=Plane(0.0)), rig, pos=(3.0, 1.0, 2.5), rot=rot)
    np.testing.assert_allclose(got, 2.5, atol=1e-5)  # planar depth to the ground plane straight below


@pytest.mark.parametrize("backend", BACKENDS)
def test_rotating_camera_and_scene_together_changes_nothing(backend: str) -> None:
    rng = np.random.default_rng(3)
    pos = np.array([1.0, -2.0, 1.5])
    rpy = torch.tensor([[0.4, -0.3, 1.1]], dtype=torch.float64)
    r = rpy_to_matrix(rpy)[0].numpy()
    balls = [(rng.uniform(-8, 8, 3), float(rng.uniform(0.3, 1.5))) for _ in range(25)]
    base = empty(spheres=[Sphere(tuple(pos + c), rad) for c, rad in balls])
    turned = empty(spheres=[Sphere(tuple(pos + r @ c), rad) for c, rad in balls])
    rig = fisheye4_rig(16)
    a = one(base, rig, pos=tuple(pos), backend=backend)
    b = one(turned, rig, pos=tuple(pos), rot=torch.from_numpy(r).float()[None], backend=backend)
    assert (np.abs(a - b) < 1e-3).mean() > 0.999
    # yaw about z also carries boxes (yaw adds) and swaps x/y cylinders at 90 degrees
    yaw = math.pi / 2
    rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    s1 = Scene(
        ground=Plane(0.0),
        boxes=[Box((5.0, 1.0, 1.0), (1.0, 0.5, 1.0), 0.3)],
        cylinders=[Cylinder((2.0, -4.0, 1.0), 0.3, 2.0, "x"), Cylinder((-3.0, 2.0, 1.0), 0.4, 1.0, "z")],
    )
    s2 = Scene(ground=Plane(0.0), boxes=[Box(tuple(rz @ [5.0, 1.0, 1.0]), (1.0, 0.5, 1.0), 0.3 + yaw)],
               cylinders=[Cylinder(tuple(rz @ [2.0, -4.0, 1.0]), 0.3, 2.0, "y"),
                          Cylinder(tuple(rz @ [-3.0, 2.0, 1.0]), 0.4, 1.0, "z")])  # fmt: skip
    rig = erp_rig(32, 64)
    a = one(s1, rig, pos=(0.0, 0.0, 1.5), backend=backend)
    b = one(s2, rig, pos=(0.0, 0.0, 1.5), rot=torch.from_numpy(rz).float()[None], backend=backend)
    assert (np.abs(a - b) < 1e-3).mean() > 0.999


# --- CPU rasteriser vs torch brute force ------------------------------------------------------------

RIGS = [erp_rig(64, 128), pinhole_rig(48, 64, 100.0), cube_rig(32), fisheye4_rig(48), dual_fisheye_rig(48, 220.0)]


@pytest.mark.parametrize("extent", [20.0, 4.0], ids=["spread", "crowded"])  # crowded: primitives all around
@pytest.mark.parametrize("rig", RIGS, ids=lambda r: r.name)
def test_cpu_rasteriser_matches_brute_force(rig, extent: float) -> None:
    rng = np.random.default_rng(11)
    bsz = 4
    scenes = SceneBatch.from_scenes([random_scene(rng, 100, k % 2 == 1, extent) for k in range(bsz)])
    pos = torch.tensor(rng.uniform([-6, -6, 0.6], [6, 6, 5], (bsz, 3)), dtype=torch.float32)
    rot = rpy_to_matrix(torch.tensor(rng.uniform(-1, 1, (bsz, 3)) * [0.6, 0.6, 3.1], dtype=torch.float32))
    cpu = render(scenes, rig, pos, rot, 30.0, backend="cpu").depth
    ref = render(scenes, rig, pos, rot, 30.0, backend="torch").depth
    assert cpu.shape == (bsz, rig.num_views, *rig.image_shape) and cpu.dtype == torch.float32
    close = (cpu - ref).abs() <= 0.01
    assert close.float().mean() >= 0.9999, f"{(~close).sum()} of {close.numel()} pixels differ by > 1 cm"
    assert 0.05 < ((ref > 0) & (ref < 30.0)).float().mean()  # the scenes are actually seen
    assert (cpu[ref > 0] > 0).float().mean() > 0.5  # and not from inside a solid everywhere


# --- RGB --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("backend", BACKENDS)
def test_rgb_shape_range_and_lit_faces(backend: str) -> None:
    rig = pinhole_rig(41, 41, 90.0)
    box = Scene(ground=None, boxes=[Box((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), 0.0, "grey")])
    rot = rpy_to_matrix(torch.tensor([[0.0, math.radians(35.0), 0.0]]))  # looking down at the box
    res = one(box, rig, pos=(-4.0, 0.0, 3.0), rot=rot, rgb=True, backend=backend)
    color, depth = res.rgb[0, 0].numpy(), res.depth[0, 0].numpy()
    assert res.rgb.shape == (1, 1, 41, 41, 3) and np.isfinite(color).all()
    assert color.min() >= 0.0 and color.max() <= 1.0
    # hit points from planar depth: the top face (z = 1, faces the sun) and the -x face (turned away)
    d = torch.einsum("ij,hwj->hwi", rot[0].double(), rig.directions(torch.float64)[0]).numpy()
    x = np.array([-4.0, 0.0, 3.0]) + d * (depth / rays(rig)[0][..., 0])[..., None]  # radial = planar / cos
    top = (depth < 50) & (np.abs(x[..., 2] - 1.0) < 1e-3)
    side = (depth < 50) & (np.abs(x[..., 0] + 1.0) < 1e-3)
    assert top.sum() > 10 and side.sum() > 10
    lum = color.mean(-1)
    assert lum[top].mean() > lum[side].mean() + 0.15
    sky = depth >= 50
    assert sky.any() and np.all(color[sky][:, 2] > color[sky][:, 0])  # sky is blue


def test_rgb_backends_agree_and_fisheye_outside_is_black() -> None:
    scene = random_scene(np.random.default_rng(4), 40)
    rig = dual_fisheye_rig(24)
    a = one(scene, rig, pos=(0.0, 0.0, 1.5), rgb=True, backend="cpu")
    b = one(scene, rig, pos=(0.0, 0.0, 1.5), rgb=True, backend="torch")
    assert a.rgb.shape == (1, 2, 24, 24, 3)
    assert (a.rgb - b.rgb).abs().amax(-1).lt(1e-3).float().mean() > 0.999
    assert torch.all(a.rgb[0][~rig.valid_mask()] == 0)


# --- bad input --------------------------------------------------------------------------------------


def test_bad_input_is_refused() -> None:
    sb = SceneBatch.from_scenes([Scene(), Scene()])
    rig = erp_rig(8, 16)
    pos, rot = torch.zeros(2, 3), torch.eye(3).expand(2, 3, 3)
    cases = [
        dict(position=torch.zeros(3, 3)),  # batch mismatch
        dict(position=torch.zeros(2, 2)),  # shape
        dict(rotation=torch.eye(3)[None]),
        dict(position=torch.tensor([[0.0, float("nan"), 0.0], [0.0, 0.0, 0.0]])),
        dict(max_range=0.0),
        dict(max_range=float("inf")),
        dict(backend="gpu"),
    ]
    for case in cases:
        kw = dict(position=pos, rotation=rot, max_range=10.0, backend="cpu") | case
        with pytest.raises(Fly360Error):
            render(sb, rig, kw["position"], kw["rotation"], kw["max_range"], backend=kw["backend"])
    with pytest.raises(Fly360Error):
        render(Scene(), rig, pos, rot, 10.0)


# --- CLI --------------------------------------------------------------------------------------------


def test_cli_writes_depth_and_rgb(tmp_path) -> None:
    import imageio.v3 as iio

    from fly360.cli import main
    from fly360.scene.io import save_scene

    scene = random_scene(np.random.default_rng(8), 30)
    path = tmp_path / "scene.json"
    save_scene(scene, path)
    common = [str(path), "--position", "1", "2", "1.5", "--rpy", "5", "-10", "30", "--max-range", "25"]
    assert main(["render", *common, "--rig", "erp", "--height", "16", "--width", "32", "--out",
                 str(tmp_path / "erp.npy"), "--rgb", str(tmp_path / "erp.png")]) == 0  # fmt: skip
    got = np.load(tmp_path / "erp.npy")
    rot = rpy_to_matrix(torch.tensor([[math.radians(a) for a in (5.0, -10.0, 30.0)]], dtype=torch.float64)).float()
    want = one(scene, erp_rig(16, 32), pos=(1.0, 2.0, 1.5), rot=rot, max_range=25.0)[0]
    assert got.shape == (16, 32) and got.dtype == np.float32
    np.testing.assert_allclose(got, want, atol=1e-5)
    assert iio.imread(tmp_path / "erp.png").shape == (16, 32, 3)
    assert main(["render", *common, "--rig", "cube", "--height", "8", "--out", str(tmp_path / "cube.npy"),
                 "--rgb", str(tmp_path / "cube.png")]) == 0  # fmt: skip
    assert np.load(tmp_path / "cube.npy").shape == (6, 8, 8)
    assert iio.imread(tmp_path / "cube.png").shape == (8, 48, 3)
    assert main(["render", *common, "--rig", "dual-fisheye", "--fov", "190", "--height", "8",
                 "--out", str(tmp_path / "f.npy"), "--renderer", "torch"]) == 0  # fmt: skip
    assert np.load(tmp_path / "f.npy").shape == (2, 8, 8)
    assert main(["render", str(tmp_path / "missing.json"), "--out", str(tmp_path / "x.npy")]) == 2
    assert main(["render", *common, "--max-range", "-1", "--out", str(tmp_path / "x.npy")]) == 2


def test_make_rig_names_render() -> None:
    for name in ("erp", "pinhole", "cube", "fisheye4", "dual-fisheye"):
        rig = make_rig(name, 8, 16 if name == "erp" else 8)
        assert one(Scene(), rig, pos=(0.0, 0.0, 1.0)).shape == (rig.num_views, *rig.image_shape)
