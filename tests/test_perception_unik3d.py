"""The UniK3D adapter against a stand-in ``unik3d`` package (no downloads), and optionally the real model."""

from __future__ import annotations

import math
import os
import sys
import types

import pytest
import torch
import torch.nn.functional as F

from fly360.errors import Fly360Error
from fly360.perception import Panorama, make_backend


class FakeSpherical:
    def __init__(self, params: torch.Tensor) -> None:
        self.params = params


class FakeUniK3D(torch.nn.Module):
    """Records how it is called; its 'distance' is 1 + 10 * red / 255 at half resolution (as a real model may
    return a different resolution), its 'depth' something else so a wrong key would show."""

    loaded: list[str] = []

    def __init__(self) -> None:
        super().__init__()
        self.resolution_level = 9
        self.calls: list[dict] = []

    @classmethod
    def from_pretrained(cls, source: str) -> FakeUniK3D:
        cls.loaded.append(source)
        if source == "missing/model":
            raise OSError("repository not found")
        return cls()

    def infer(self, rgb, camera=None, normalize=True):
        self.calls.append({"rgb": rgb, "camera": camera, "normalize": normalize})
        dist = 1.0 + 10.0 * rgb[:, :1] / 255.0
        dist = F.interpolate(dist, scale_factor=0.5, mode="bilinear", align_corners=False)
        return {"distance": dist, "depth": torch.zeros_like(dist), "confidence": torch.ones_like(dist)}


@pytest.fixture
def fake_unik3d(monkeypatch):
    pkg, models, utils, camera = (types.ModuleType(n) for n in ("unik3d", "unik3d.models", "unik3d.utils",
                                                                  "unik3d.utils.camera"))  # fmt: skip
    models.UniK3D, camera.Spherical = FakeUniK3D, FakeSpherical
    pkg.models, pkg.utils, utils.camera = models, utils, camera
    for name, mod in (("unik3d", pkg), ("unik3d.models", models), ("unik3d.utils", utils),
                      ("unik3d.utils.camera", camera)):  # fmt: skip
        monkeypatch.setitem(sys.modules, name, mod)
    FakeUniK3D.loaded = []
    return FakeUniK3D


def test_adapter_calls_unik3d_with_a_spherical_camera_and_uses_distance(fake_unik3d, tmp_path):
    backend = make_backend("unik3d", checkpoint=tmp_path, resolution_level=3)
    assert fake_unik3d.loaded == [str(tmp_path)] and backend.model.resolution_level == 3
    assert backend.input_shape == (256, 512)
    g = torch.Generator().manual_seed(0)
    rgb = torch.rand(2, 3, 16, 32, generator=g)
    out = backend.estimate(Panorama(rgb))
    call = backend.model.calls[-1]
    assert call["normalize"] is True
    assert torch.allclose(call["rgb"], rgb * 255.0)  # 0-255 input, the model normalises
    p = call["camera"].params.tolist()
    assert p[4:6] == [32, 16] and p[6] == pytest.approx(math.pi) and p[7] == pytest.approx(math.pi / 2)
    want = F.interpolate(F.interpolate(1 + 10 * rgb[:, :1], scale_factor=0.5, mode="bilinear"), size=(16, 32),
                         mode="bilinear")[:, 0]  # fmt: skip
    assert out.shape == (2, 16, 32) and torch.allclose(out, want, atol=1e-5)


def test_adapter_hub_id_default_and_errors(fake_unik3d, tmp_path):
    make_backend("unik3d")
    make_backend("unik3d", checkpoint="lpiccinelli/unik3d-vits")
    assert fake_unik3d.loaded == ["lpiccinelli/unik3d-vitl", "lpiccinelli/unik3d-vits"]
    with pytest.raises(Fly360Error, match="does not exist"):
        make_backend("unik3d", checkpoint=tmp_path / "a" / "b")
    with pytest.raises(Fly360Error, match="cannot load UniK3D"):
        make_backend("unik3d", checkpoint="missing/model")
    with pytest.raises(Fly360Error, match="resolution_level"):
        make_backend("unik3d", checkpoint=tmp_path, resolution_level=12)


def test_adapter_without_unik3d_installed_says_how_to_get_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "unik3d", None)  # import of a None entry raises ModuleNotFoundError
    with pytest.raises(Fly360Error, match="install it"):
        make_backend("unik3d")


@pytest.mark.skipif(not os.environ.get("FLY360_UNIK3D_CHECKPOINT"), reason="set FLY360_UNIK3D_CHECKPOINT to a model")
def test_real_unik3d_gives_plausible_metric_distance():
    from fly360.cameras import erp_rig
    from fly360.render import render
    from fly360.scene.generators import generate
    from fly360.scene.primitives import SceneBatch

    scene = generate("park", 0, spawn_count=2)
    batch = SceneBatch.from_scenes([scene])
    pos, rot = torch.tensor([scene.spawn_points[0]], dtype=torch.float32), torch.eye(3)[None]
    shot = render(batch, erp_rig(256, 512), pos, rot, 30.0, rgb=True)
    backend = make_backend("unik3d", checkpoint=os.environ["FLY360_UNIK3D_CHECKPOINT"])
    est = backend.estimate(Panorama(shot.rgb[:, 0].permute(0, 3, 1, 2).contiguous()))
    truth = shot.depth[:, 0]
    near = truth < 30.0
    assert est.shape == truth.shape and bool(torch.isfinite(est).all())
    abs_rel = ((est - truth).abs() / truth)[near].mean()
    assert abs_rel < 0.5  # a generic model on synthetic shading: metric, roughly right, not exact
