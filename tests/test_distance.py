"""Closed-form signed distance against dense surface sampling and independent formulas."""

from __future__ import annotations

import math

import pytest
import torch

from fly360.errors import Fly360Error
from fly360.scene import Box, Cylinder, Plane, Scene, SceneBatch, Sphere
from fly360.scene.distance import nearest_obstacle, signed_distance

AXIS_INDEX = {"x": 0, "y": 1, "z": 2}


def _grid(n: int, lo: float, hi: float) -> torch.Tensor:
    return torch.linspace(lo, hi, n, dtype=torch.float64)


def _sphere_surface(s: Sphere, n: int = 200) -> torch.Tensor:
    th, ph = torch.meshgrid(_grid(n, 0, math.pi), _grid(2 * n, -math.pi, math.pi), indexing="ij")
    d = torch.stack([th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos()], -1).reshape(-1, 3)
    return torch.tensor(s.center, dtype=torch.float64) + s.radius * d


def _cylinder_surface(c: Cylinder, n: int = 150) -> torch.Tensor:
    """Mantle and both caps, sampled in the cylinder's own (radial, radial, axial) coordinates."""
    ph, a = torch.meshgrid(_grid(2 * n, -math.pi, math.pi), _grid(n, -c.half_length, c.half_length), indexing="ij")
    mantle = torch.stack([c.radius * ph.cos(), c.radius * ph.sin(), a], -1).reshape(-1, 3)
    ph, rr = torch.meshgrid(_grid(2 * n, -math.pi, math.pi), _grid(n, 0, c.radius), indexing="ij")
    disc = torch.stack([rr * ph.cos(), rr * ph.sin(), torch.zeros_like(rr)], -1).reshape(-1, 3)
    caps = torch.cat([disc + torch.tensor([0, 0, s * c.half_length], dtype=torch.float64) for s in (-1, 1)])
    local = torch.cat([mantle, caps])
    # local (u, v, axial) -> world: the axial coordinate goes to the cylinder's axis
    k = AXIS_INDEX[c.axis]
    order = {0: [2, 0, 1], 1: [1, 2, 0], 2: [0, 1, 2]}[k]
    return local[:, order] + torch.tensor(c.center, dtype=torch.float64)


def _box_surface(b: Box, n: int = 120) -> torch.Tensor:
    h = torch.tensor(b.half_extents, dtype=torch.float64)
    faces = []
    for k in range(3):
        i, j = [m for m in range(3) if m != k]
        u, v = torch.meshgrid(_grid(n, -h[i], h[i]), _grid(n, -h[j], h[j]), indexing="ij")
        for s in (-1.0, 1.0):
            f = torch.zeros(n * n, 3, dtype=torch.float64)
            f[:, i], f[:, j], f[:, k] = u.reshape(-1), v.reshape(-1), s * h[k]
            faces.append(f)
    local = torch.cat(faces)
    c, s = math.cos(b.yaw), math.sin(b.yaw)
    rot = torch.tensor([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=torch.float64)
    return local @ rot.T + torch.tensor(b.center, dtype=torch.float64)


def _inside(prim: Sphere | Cylinder | Box, p: torch.Tensor) -> torch.Tensor:
    """Independent point-in-solid tests."""
    q = p - torch.tensor(prim.center, dtype=torch.float64)
    if isinstance(prim, Sphere):
        return q.norm(dim=-1) < prim.radius
    if isinstance(prim, Cylinder):
        k = AXIS_INDEX[prim.axis]
        radial = torch.cat([q[:, :k], q[:, k + 1 :]], 1).norm(dim=-1)
        return (radial < prim.radius) & (q[:, k].abs() < prim.half_length)
    c, s = math.cos(prim.yaw), math.sin(prim.yaw)
    local = torch.stack([c * q[:, 0] + s * q[:, 1], -s * q[:, 0] + c * q[:, 1], q[:, 2]], -1)
    return (local.abs() < torch.tensor(prim.half_extents, dtype=torch.float64)).all(-1)


PRIMITIVES = [
    Sphere((0.5, -1.0, 2.0), 1.3),
    Cylinder((1.0, 2.0, 3.0), 0.7, 1.5, "x"),
    Cylinder((-1.0, 0.5, 2.0), 0.4, 0.9, "y"),
    Cylinder((0.0, 0.0, 2.5), 1.1, 0.6, "z"),
    Box((0.0, 1.0, 2.0), (1.2, 0.5, 0.8), 0.0),
    Box((1.0, -0.5, 3.0), (0.9, 1.4, 0.6), 0.7),
]


def _single(prim: Sphere | Cylinder | Box) -> SceneBatch:
    kind = {Sphere: "spheres", Cylinder: "cylinders", Box: "boxes"}[type(prim)]
    return SceneBatch.from_scenes([Scene(ground=None, **{kind: [prim]})])


@pytest.mark.parametrize("backend", ["numba", "torch"])
@pytest.mark.parametrize("prim", PRIMITIVES, ids=lambda p: f"{type(p).__name__}-{getattr(p, 'axis', '')}")
def test_against_dense_surface_sampling(prim: Sphere | Cylinder | Box, backend: str) -> None:
    gen = torch.Generator().manual_seed(1)
    centre = torch.tensor(prim.center, dtype=torch.float64)
    # queries both inside and outside: some close to the surface, some far
    pts = centre + (torch.rand(200, 3, generator=gen, dtype=torch.float64) - 0.5) * 5.0
    surf = {Sphere: _sphere_surface, Cylinder: _cylinder_surface, Box: _box_surface}[type(prim)](prim)
    ref = torch.cdist(pts, surf).min(1).values
    inside = _inside(prim, pts)
    assert inside.any() and (~inside).any()
    ref = torch.where(inside, -ref, ref)
    near = nearest_obstacle(pts[None], _single(prim), backend=backend)
    got = near.distance[0]
    assert torch.allclose(got, ref, atol=2.5e-2), (got - ref).abs().max()
    assert torch.allclose(signed_distance(pts[None], _single(prim), backend=backend)[0], got, atol=1e-12)
    # nearest point is on the sampled surface, and the identities the simulator relies on hold
    assert torch.cdist(near.point[0], surf).min(1).values.max() < 2.5e-2
    assert torch.allclose(near.normal[0].norm(dim=-1), torch.ones(200, dtype=torch.float64), atol=1e-9)
    assert torch.allclose((pts - near.point[0]).norm(dim=-1), got.abs(), atol=1e-9)
    assert torch.allclose(((pts - near.point[0]) * near.normal[0]).sum(-1), got, atol=1e-9)


def test_box_edges_and_corners_exact() -> None:
    box = Box((1.0, 2.0, 3.0), (1.0, 2.0, 0.5), yaw=0.4)
    c, s = math.cos(0.4), math.sin(0.4)

    def world(local: list[float]) -> list[float]:
        x, y, z = local
        return [1.0 + c * x - s * y, 2.0 + s * x + c * y, 3.0 + z]

    local = [
        [1.0 + 3.0, 2.0 + 4.0, 0.0],  # beside the vertical edge at (+x, +y): distance 5
        [-1.0 - 1.0, -2.0 - 2.0, 0.5 + 2.0],  # beyond the corner (-,-,+): distance 3
        [0.2, 2.0 + 0.7, 0.1],  # facing the +y face
        [0.9, 0.0, 0.0],  # inside, 0.1 from the +x face, 0.5 from the z faces
        [0.0, 1.9, -0.45],  # inside, 0.05 from the -z face
    ]
    pts = torch.tensor([[world(p) for p in local]], dtype=torch.float64)
    near = nearest_obstacle(pts, _single(box))
    assert torch.allclose(near.distance[0], torch.tensor([5.0, 3.0, 0.7, -0.1, -0.05], dtype=torch.float64))
    assert torch.allclose(near.point[0, 1], torch.tensor(world([-1.0, -2.0, 0.5]), dtype=torch.float64))
    assert torch.allclose(near.normal[0, 4], torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64))


@pytest.mark.parametrize("axis", ["x", "y", "z"])
def test_cylinder_rim_and_caps_exact(axis: str) -> None:
    cyl = Cylinder((0.5, -0.5, 2.0), 1.0, 2.0, axis)
    k = AXIS_INDEX[axis]
    r_dir = [0.0, 0.0, 0.0]
    r_dir[(k + 1) % 3] = 1.0

    def world(radial: float, axial: float) -> list[float]:
        return [cyl.center[m] + (axial if m == k else radial * r_dir[m]) for m in range(3)]

    cases = [
        (1.0 + 3.0, 2.0 + 4.0, 5.0),  # beyond the rim
        (0.3, 2.0 + 1.5, 1.5),  # above a cap
        (2.5, 0.5, 1.5),  # beside the mantle
        (0.5, 1.8, -0.2),  # inside, nearer the cap
        (0.9, 0.2, -0.1),  # inside, nearer the mantle
        (0.0, -1.0, -1.0),  # inside on the axis (radial direction degenerate), mantle and cap tie
    ]
    pts = torch.tensor([[world(r, a) for r, a, _ in cases]], dtype=torch.float64)
    near = nearest_obstacle(pts, _single(cyl))
    assert torch.allclose(near.distance[0], torch.tensor([d for *_, d in cases], dtype=torch.float64))
    assert torch.allclose(near.point[0, 0], torch.tensor(world(1.0, 2.0), dtype=torch.float64))
    assert torch.isfinite(near.normal).all()


def test_planes_padding_and_velocity() -> None:
    moving = Sphere((0.0, 0.0, 5.0), 1.0, velocity=(1.0, 2.0, 3.0))
    scenes = [
        Scene(ground=Plane(0.5), ceiling=Plane(10.0), spheres=[moving]),
        Scene(ground=None, boxes=[Box((0.0, 0.0, 2.0), (1.0, 1.0, 1.0))]),  # padded sphere slot must not count
        Scene(ground=None),  # nothing at all
    ]
    batch = SceneBatch.from_scenes(scenes)
    pts = torch.tensor([[[3.0, 3.0, 1.0], [0.0, 0.0, 9.5], [0.0, 0.0, 3.5], [7.0, 0.0, 0.0]]] * 3)
    pts[1, 3] = torch.tensor([1e5, 1e5, 1e5])  # right at the padding position
    near = nearest_obstacle(pts, batch)
    assert torch.allclose(near.distance[0], torch.tensor([0.5, 0.5, 0.5, -0.5]))
    assert torch.allclose(near.normal[0, 1], torch.tensor([0.0, 0.0, -1.0]))
    assert torch.allclose(near.velocity[0, 2], torch.tensor([1.0, 2.0, 3.0]))
    assert torch.allclose(near.velocity[0, 0], torch.zeros(3))
    assert near.distance[1, 3] > 1e4  # the padding slot at 1e5 is ignored; only the real box counts
    assert torch.isinf(near.distance[2]).all() and (near.normal[2] == 0).all()


def test_batched_matches_per_scene_and_gradient() -> None:
    gen = torch.Generator().manual_seed(3)
    scenes = [Scene(spheres=[PRIMITIVES[0]], cylinders=PRIMITIVES[1:4]), Scene(boxes=PRIMITIVES[4:], ground=None)]
    batch = SceneBatch.from_scenes(scenes)
    pts = torch.rand(2, 50, 3, generator=gen, dtype=torch.float64) * 4 - torch.tensor([2.0, 2.0, -0.5])
    together = signed_distance(pts, batch)
    for k, s in enumerate(scenes):
        assert torch.allclose(together[k], signed_distance(pts[k : k + 1], SceneBatch.from_scenes([s]))[0])
    # the gradient of the distance is the normal (unit, finite)
    pts.requires_grad_(True)
    near = nearest_obstacle(pts, batch)
    near.distance.sum().backward()
    assert torch.allclose(pts.grad, near.normal.detach(), atol=1e-6)


def test_bad_input_refused() -> None:
    batch = SceneBatch.from_scenes([Scene()])
    with pytest.raises(Fly360Error, match="batch"):
        signed_distance(torch.zeros(2, 3, 3), batch)
    with pytest.raises(Fly360Error, match=r"\(B, P, 3\)"):
        signed_distance(torch.zeros(1, 3), batch)


def test_time_offset_matches_moved_scene() -> None:
    gen = torch.Generator().manual_seed(5)
    scene = Scene(
        spheres=[Sphere((0.0, 0.0, 2.0), 0.5, velocity=(2.0, 0.0, 0.0))],
        cylinders=[Cylinder((3.0, 1.0, 1.0), 0.3, 1.0, "z", velocity=(0.0, -1.0, 0.0))],
        boxes=[Box((-2.0, 2.0, 1.5), (0.5, 0.5, 0.5), 0.2, velocity=(0.5, 0.5, 1.0))],
    )
    batch = SceneBatch.from_scenes([scene, scene])
    pts = torch.rand(2, 40, 3, generator=gen) * 6 - torch.tensor([3.0, 3.0, 0.0])
    times = torch.tensor([[0.0, 0.3, -0.7, 1.1]]).repeat(2, 10)
    got = nearest_obstacle(pts, batch, time=times)
    for t in (0.0, 0.3, -0.7, 1.1):
        sel = times[0] == t
        ref = nearest_obstacle(pts[:, sel], batch.moved(t))
        assert torch.allclose(got.distance[:, sel], ref.distance, atol=1e-5)
        assert torch.allclose(got.point[:, sel], ref.point, atol=1e-5)
    with pytest.raises(Fly360Error, match="time"):
        nearest_obstacle(pts, batch, time=torch.zeros(2, 3))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_numba_and_torch_search_agree(dtype: torch.dtype) -> None:
    gen = torch.Generator().manual_seed(8)

    def u(lo: float, hi: float) -> float:
        return lo + (hi - lo) * float(torch.rand((), generator=gen))

    scenes = []
    for k in range(5):
        s = Scene(ground=Plane(u(-1, 0)) if k % 2 else None, ceiling=Plane(u(4, 6)) if k % 3 == 0 else None)
        for _ in range(1 + k * 3):
            c, v = (u(-4, 4), u(-4, 4), u(0, 5)), (u(-2, 2), u(-2, 2), u(-1, 1))
            s.spheres.append(Sphere(c, u(0.2, 1.0), velocity=v))
            s.cylinders.append(Cylinder(c[::-1], u(0.1, 0.6), u(0.2, 1.5), "xyz"[k % 3], velocity=v))
            s.boxes.append(Box((c[1], c[0], c[2]), (u(0.1, 1), u(0.1, 1), u(0.1, 1)), u(-3, 3), velocity=v))
        scenes.append(s)
    batch = SceneBatch.from_scenes(scenes)
    pts = (torch.rand(5, 300, 3, generator=gen) * 10 - torch.tensor([5.0, 5.0, 0.0])).to(dtype)
    times = (torch.rand(5, 300, generator=gen) - 0.5).to(dtype)
    a = nearest_obstacle(pts, batch, times, backend="numba")
    b = nearest_obstacle(pts, batch, times, backend="torch")
    tol = 1e-5 if dtype == torch.float32 else 1e-12
    finite = torch.isfinite(a.distance)
    assert torch.equal(finite, torch.isfinite(b.distance)) and finite.float().mean() > 0.9
    assert torch.allclose(a.distance[finite], b.distance[finite], atol=tol)
    assert torch.allclose(a.point, b.point, atol=100 * tol) and torch.allclose(a.normal, b.normal, atol=100 * tol)
    with pytest.raises(Fly360Error, match="backend"):
        signed_distance(pts, batch, backend="cuda-magic")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_matches_cpu() -> None:
    gen = torch.Generator().manual_seed(9)
    scene = Scene(spheres=PRIMITIVES[:1], cylinders=PRIMITIVES[1:4], boxes=PRIMITIVES[4:], ceiling=Plane(6.0))
    batch = SceneBatch.from_scenes([scene, Scene(boxes=PRIMITIVES[4:5])])
    pts = torch.rand(2, 500, 3, generator=gen) * 6 - torch.tensor([3.0, 3.0, 0.0])
    times = torch.rand(2, 500, generator=gen)
    cpu = nearest_obstacle(pts, batch, times)
    gpu = nearest_obstacle(pts.cuda(), batch.to("cuda"), times.cuda())
    assert gpu.distance.is_cuda
    assert torch.allclose(gpu.distance.cpu(), cpu.distance, atol=1e-5)
    assert torch.allclose(gpu.point.cpu(), cpu.point, atol=1e-4)
