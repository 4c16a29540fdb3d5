"""Camera models and resampling, against independent formulas."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from fly360.cameras import (
    CUBE_FACE_MOUNTS,
    Rig,
    View,
    cube_rig,
    dual_fisheye_rig,
    erp_rig,
    fisheye4_rig,
    make_rig,
    pinhole_rig,
    resample,
)
from fly360.geometry import matrix_to_rpy, rpy_deg_matrix, rpy_to_matrix

ALL_RIGS = [erp_rig(16, 32), pinhole_rig(12, 16, 70.0), cube_rig(10), fisheye4_rig(12), dual_fisheye_rig(12)]


def test_erp_pixel_directions_follow_design_formula() -> None:
    h, w = 8, 16
    d = erp_rig(h, w).directions(torch.float64)[0]
    for i, j in [(0, 0), (3, 7), (4, 8), (7, 15)]:
        lat = math.pi / 2 - math.pi * (i + 0.5) / h
        lon = math.pi - 2 * math.pi * (j + 0.5) / w
        expected = [math.cos(lat) * math.cos(lon), math.cos(lat) * math.sin(lon), math.sin(lat)]
        assert np.allclose(d[i, j].numpy(), expected)
    # centre columns look forward, left half of the image shows the left side (+y), row 0 is up
    assert d[h // 2, w // 2 - 1, 0] > 0.9 and d[h // 2, w // 4, 1] > 0.9 and d[0, 0, 2] > 0.9


@pytest.mark.parametrize("rig", ALL_RIGS, ids=lambda r: r.name)
def test_directions_are_unit_and_project_back_to_their_pixel(rig) -> None:
    dirs = rig.directions(torch.float64)
    assert torch.allclose(torch.linalg.norm(dirs, dim=-1), torch.ones(()).double())
    for vi, view in enumerate(rig.views):
        local = torch.einsum("ji,hwj->hwi", view.rotation(), dirs[vi])
        col, row, valid = view.project_local(local)
        h, w = view.height, view.width
        jj, ii = torch.meshgrid(torch.arange(w) + 0.5, torch.arange(h) + 0.5, indexing="xy")
        mask = view.valid_mask()
        assert torch.equal(valid, mask)
        assert torch.allclose(col[mask], jj.double()[mask], atol=1e-9)
        assert torch.allclose(row[mask], ii.double()[mask], atol=1e-9)


def test_pinhole_matches_independent_projection() -> None:
    view = View("pinhole", 30, 40, 60.0)
    f = 20 / math.tan(math.radians(30))
    d = view.local_directions()
    # pixel (i, j): image right = -y, image down = -z
    i, j = 5, 33
    u, v = j + 0.5 - 20, i + 0.5 - 15
    expected = np.array([f, -u, -v]) / math.sqrt(f * f + u * u + v * v)
    assert np.allclose(d[i, j].numpy(), expected)


def test_fisheye_is_equidistant() -> None:
    view = View("fisheye", 41, 41, 200.0)
    d = view.local_directions()
    # angle from the optical axis grows linearly with image radius
    centre = 20
    angles = [math.degrees(math.acos(float(d[centre, centre + k, 0]))) for k in range(0, 21)]
    radii = [abs(centre + k + 0.5 - 20.5) for k in range(0, 21)]
    slope = 100.0 / 20.5
    assert np.allclose(angles, np.array(radii) * slope, atol=1e-6)
    assert view.valid_mask()[centre, 0] and not view.valid_mask()[0, 0]


def test_cube_faces_point_where_named() -> None:
    rig = cube_rig(8)
    expected = {
        "front": (1, 0, 0),
        "right": (0, -1, 0),
        "back": (-1, 0, 0),
        "left": (0, 1, 0),
        "up": (0, 0, 1),
        "down": (0, 0, -1),
    }
    axes = rig.axes().numpy()
    for k, name in enumerate(CUBE_FACE_MOUNTS):
        assert np.allclose(axes[k], expected[name], atol=1e-6), name


def test_fisheye4_axes_and_rig_names() -> None:
    axes = fisheye4_rig(8).axes().numpy()
    yaws = np.degrees(np.arctan2(axes[:, 1], axes[:, 0]))
    assert np.allclose(yaws, [45, -45, 135, -135])
    for name in ("erp", "pinhole", "cube", "fisheye4", "dual-fisheye"):
        assert make_rig(name, 8, 16 if name == "erp" else 8).name == name
    with pytest.raises(ValueError, match="unknown rig"):
        make_rig("sphere", 8)


def test_rpy_convention() -> None:
    # yaw 90 turns body x to world +y; pitch +90 turns the nose down; roll +90 turns body y to world +z
    assert np.allclose(rpy_deg_matrix(0, 0, 90) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    assert np.allclose(rpy_deg_matrix(0, 90, 0) @ [1, 0, 0], [0, 0, -1], atol=1e-12)
    assert np.allclose(rpy_deg_matrix(90, 0, 0) @ [0, 1, 0], [0, 0, 1], atol=1e-12)
    rpy = torch.tensor([[0.3, -0.4, 2.0], [-1.0, 0.2, -3.0]], dtype=torch.float64)
    assert torch.allclose(matrix_to_rpy(rpy_to_matrix(rpy)), rpy)


# --- resampling against an analytic world: distance to an axis-aligned box around the camera -------------

HALF = torch.tensor([3.0, 5.0, 2.0], dtype=torch.float64)


def box_radial_distance(dirs: torch.Tensor) -> torch.Tensor:
    """Radial distance from the origin to the inside of an axis-aligned box along each direction."""
    return (HALF / dirs.abs().clamp_min(1e-12)).min(-1).values


def analytic_images(rig) -> torch.Tensor:
    radial = box_radial_distance(rig.directions(torch.float64))
    stored = radial * rig.radial_to_stored(torch.float64)
    return torch.where(rig.valid_mask(), stored, torch.zeros_like(stored))[None]


@pytest.mark.parametrize(
    "src",
    [cube_rig(48), dual_fisheye_rig(64), fisheye4_rig(64)],
    ids=lambda r: r.name,
)
def test_multi_view_to_erp_matches_direct_erp(src) -> None:
    dst = erp_rig(32, 64)
    out = resample(analytic_images(src), src, dst)
    direct = analytic_images(dst)
    rel = ((out - direct).abs() / direct)[0, 0]
    # bilinear interpolation blurs the box's edges; elsewhere the planar/radial bookkeeping must be exact
    assert torch.quantile(rel.flatten(), 0.9) < 0.003
    assert rel.max() < 0.05


def test_erp_to_pinhole_and_planar_convention() -> None:
    src, dst = erp_rig(128, 256), pinhole_rig(24, 32, 80.0)
    out = resample(analytic_images(src), src, dst)
    direct = analytic_images(dst)
    # the front wall is at x = 3: planar depth is 3 wherever the ray hits that wall
    assert torch.allclose(direct[0, 0, 12, 16], torch.tensor(3.0, dtype=torch.float64))
    rel = ((out - direct).abs() / direct)[0, 0]
    assert torch.quantile(rel.flatten(), 0.9) < 0.005


def test_resample_color_and_batch_shapes() -> None:
    src, dst = cube_rig(16), erp_rig(16, 32)
    colour = torch.rand(2, 6, 3, 16, 16)
    out = resample(colour, src, dst, kind="color", mode="nearest")
    assert out.shape == (2, 1, 3, 16, 32)
    # nearest sampling of colour only picks existing values
    assert torch.isin(out, colour).all()


def test_resample_refuses_wrong_shapes() -> None:
    with pytest.raises(ValueError, match="expected images of shape"):
        resample(torch.zeros(1, 5, 16, 16), cube_rig(16), erp_rig(8, 16))
    with pytest.raises(ValueError, match="has \\(16, 16\\) images"):
        resample(torch.zeros(1, 6, 8, 8), cube_rig(16), erp_rig(8, 16))


def test_erp_seam_wraps() -> None:
    """A smooth function of longitude sampled across the seam stays smooth (no border clamping)."""
    src = erp_rig(16, 64)
    lon_src = torch.atan2(src.directions(torch.float64)[0, ..., 1], src.directions(torch.float64)[0, ..., 0])
    img = (2.0 + torch.cos(lon_src))[None, None]
    rotated = View("pinhole", 8, 16, 60.0, (0.0, 0.0, 180.0))  # looks backward, straight at the seam
    back = Rig("pinhole", (rotated,))
    out = resample(img, src, back, kind="color")[0, 0]
    dirs = back.directions(torch.float64)[0]
    expected = 2.0 + dirs[..., 0] / torch.linalg.norm(dirs[..., :2], dim=-1)
    assert torch.allclose(out, expected, atol=0.01)


def test_rendered_cube_resampled_to_erp_agrees_with_rendered_erp() -> None:
    """The issue's check on a real scene: cube faces rendered, resampled to ERP, against ERP rendered directly."""
    from fly360.policies import encode_depth
    from fly360.render import render
    from fly360.scene import SceneBatch
    from fly360.scene.generators import generate

    scene = generate("park", 1)
    batch = SceneBatch.from_scenes([scene])
    position = torch.tensor([scene.spawn_points[0]], dtype=torch.float32)
    rotation = rpy_to_matrix(torch.tensor([[0.05, -0.1, 0.7]]))
    erp = erp_rig(64, 128)
    cube = cube_rig(96)
    direct = render(batch, erp, position, rotation, 40.0).depth
    faces = render(batch, cube, position, rotation, 40.0).depth
    resampled = resample(faces, cube, erp, mode="nearest", max_range=40.0)
    rel = ((resampled - direct).abs() / direct)[0, 0]
    # Sub-pixel direction differences move silhouettes and, near the horizon, the grazing ground a lot in
    # metres; in the policy's inverse-depth encoding the two images agree almost everywhere.
    encoded_gap = (encode_depth(resampled) - encode_depth(direct)).abs()
    assert float((encoded_gap < 0.05).float().mean()) > 0.995
    assert float((rel < 0.05).float().mean()) > 0.97
    assert float(rel.median()) < 0.005
    # without max_range, planar misses (40 m on the face) would read as radial distances beyond 40 m
    naive = resample(faces, cube, erp, mode="nearest")
    assert float((naive > 40.5).float().mean()) > 0.2
