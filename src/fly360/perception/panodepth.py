"""``panodepth``: a small panoramic depth network (RGB ERP in, metric radial distance out) and its backend.

Network: a U-Net (stride-2 encoder, nearest-upsampling decoder with skip connections) whose every 3x3 conv
is preceded by :class:`~fly360.spherical.SphericalPad` (circular in longitude, reflected over the
poles), so the seam at longitude +-180 degrees and the poles are not borders. Two fixed input channels give
the latitude (sin and cos of each row's elevation), since where a pixel sits in the panorama says much about
its likely distance (ground below, sky above) even with the body tilted.

Output parametrisation (metric, bounded, never normalised per frame): the last conv gives ``z`` per pixel and
``1 / d = 1 / max_depth + sigmoid(z) (1 / min_depth - 1 / max_depth)``, so ``d`` lies in
``[min_depth, max_depth]`` by construction and the resolution of the output is finest close by, where the
policy needs it. The bias of the last conv starts at ``init_depth``, a typical distance.

Checkpoints are a directory with ``model.safetensors`` and ``config.json`` (format ``fly360-panodepth``), the
layout of :mod:`fly360.policies.checkpoint`; :func:`load_backend` refuses anything that does not match.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from fly360 import __version__
from fly360.errors import Fly360Error
from fly360.perception.base import Panorama, check_rgb
from fly360.runs import checkpoint as checkpoint_files
from fly360.shipped import weights_dir
from fly360.spherical import SphericalPad

FORMAT = "fly360-panodepth"
FORMAT_VERSION = 1
WEIGHTS, CONFIG = checkpoint_files.WEIGHTS, checkpoint_files.CONFIG
DEFAULT_WEIGHTS = weights_dir() / "panodepth"  # the shipped network (package data)


@dataclass(frozen=True)
class PanoDepthConfig:
    """Architecture of a panodepth network (all of it is recorded in ``config.json``)."""

    height: int = 64  # input and output ERP size (width = 2 height)
    width: int = 128
    channels: tuple[int, ...] = (16, 24, 32, 48, 64)  # per U-Net level; level k runs at 1 / 2^k resolution
    min_depth: float = 0.3  # metres: the output range
    max_depth: float = 30.0
    init_depth: float = 6.0  # metres: the output of a fresh network

    def __post_init__(self) -> None:
        if not (isinstance(self.height, int) and isinstance(self.width, int)) or self.width != 2 * self.height:
            raise Fly360Error(f"panodepth: the ERP input must be H x 2H, got {self.height}x{self.width}")
        chans = tuple(self.channels)
        if not chans or any(not isinstance(c, int) or c < 1 for c in chans):
            raise Fly360Error(f"panodepth: channels must be positive integers, got {self.channels}")
        step = 2 ** (len(chans) - 1)
        if self.height % step:
            raise Fly360Error(
                f"panodepth: height {self.height} must be divisible by {step} for {len(chans)} U-Net levels"
            )
        if not 0 < self.min_depth < self.init_depth < self.max_depth:
            raise Fly360Error(
                "panodepth: need 0 < min_depth < init_depth < max_depth, got "
                f"{self.min_depth}, {self.init_depth}, {self.max_depth}"
            )
        object.__setattr__(self, "channels", chans)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["channels"] = list(self.channels)
        return d

    @staticmethod
    def from_dict(data: dict[str, Any]) -> PanoDepthConfig:
        names = {f.name for f in fields(PanoDepthConfig)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise Fly360Error(f"panodepth: unknown network option(s) {', '.join(unknown)}; options: {sorted(names)}")
        data = dict(data)
        if "channels" in data:
            data["channels"] = tuple(data["channels"])
        return PanoDepthConfig(**data)


def _conv(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(SphericalPad(1), nn.Conv2d(cin, cout, 3, stride), nn.LeakyReLU(0.1))


class PanoDepthNet(nn.Module):
    """``forward(rgb (B, 3, H, W) in [0, 1]) -> depth (B, H, W)`` metres radial distance."""

    def __init__(self, config: PanoDepthConfig | None = None) -> None:
        super().__init__()
        self.config = c = config or PanoDepthConfig()
        ch = c.channels
        lat = (0.5 - (torch.arange(c.height, dtype=torch.float32) + 0.5) / c.height) * math.pi  # row elevation
        coords = torch.stack([torch.sin(lat), torch.cos(lat)])[:, :, None].expand(2, c.height, c.width)
        self.register_buffer("coords", coords.contiguous(), persistent=False)
        self.stem = nn.Sequential(_conv(5, ch[0]), _conv(ch[0], ch[0]))
        self.down = nn.ModuleList(
            nn.Sequential(_conv(a, b, 2), _conv(b, b)) for a, b in zip(ch[:-1], ch[1:], strict=True)
        )
        self.up = nn.ModuleList(_conv(b + a, a) for a, b in zip(ch[:-1], ch[1:], strict=True))
        self.head = nn.Sequential(SphericalPad(1), nn.Conv2d(ch[0], 1, 3))
        inv_min, inv_max = 1.0 / c.max_depth, 1.0 / c.min_depth
        frac = (1.0 / c.init_depth - inv_min) / (inv_max - inv_min)
        with torch.no_grad():
            self.head[1].weight.mul_(0.1)
            self.head[1].bias.fill_(math.log(frac / (1.0 - frac)))

    def inverse_depth(self, rgb: Tensor) -> Tensor:
        """``1 / d`` as ``(B, H, W)``: the network's native output (bounded, smooth in the logit)."""
        c = self.config
        x = torch.cat([rgb * 2.0 - 1.0, self.coords.expand(rgb.shape[0], -1, -1, -1).to(rgb.dtype)], 1)
        skips = [self.stem(x)]
        for block in self.down:
            skips.append(block(skips[-1]))
        y = skips.pop()
        for block in reversed(self.up):
            skip = skips.pop()
            y = block(torch.cat([F.interpolate(y, scale_factor=2.0, mode="nearest"), skip], 1))
        z = self.head(y)[:, 0]
        return 1.0 / c.max_depth + torch.sigmoid(z) * (1.0 / c.min_depth - 1.0 / c.max_depth)

    def forward(self, rgb: Tensor) -> Tensor:
        c = self.config
        if rgb.dim() != 4 or tuple(rgb.shape[1:]) != (3, c.height, c.width):
            raise Fly360Error(
                f"panodepth network takes (B, 3, {c.height}, {c.width}) RGB, got {tuple(rgb.shape)} "
                "(the backend's estimate() resizes other panorama sizes)"
            )
        return 1.0 / self.inverse_depth(rgb)

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())


def resize_rgb(rgb: Tensor, height: int, width: int) -> Tensor:
    """ERP RGB to ``height x width``: area averaging when shrinking (no aliasing), bilinear when growing."""
    if tuple(rgb.shape[-2:]) == (height, width):
        return rgb
    if rgb.shape[-2] >= height:
        return F.interpolate(rgb, size=(height, width), mode="area")
    return F.interpolate(rgb, size=(height, width), mode="bilinear", align_corners=False).clamp(0.0, 1.0)


def resize_depth(depth: Tensor, height: int, width: int) -> Tensor:
    """Depth ``(B, h, w)`` to ``(B, height, width)``, interpolated bilinearly in inverse depth (so a far and a
    near pixel blend toward the near one rather than to a mid-air average)."""
    if tuple(depth.shape[-2:]) == (height, width):
        return depth
    inv = F.interpolate((1.0 / depth)[:, None], size=(height, width), mode="bilinear", align_corners=False)
    return 1.0 / inv[:, 0]


class PanoDepthBackend:
    """The ``panodepth`` depth backend: any ``H x 2H`` RGB panorama in, metric radial distance out.

    A panorama of another size than the network's is resized to it (area average down, bilinear up) and the
    depth is brought back to the panorama's size bilinearly in inverse depth, so the output always matches
    the input pixels.
    """

    name = "panodepth"

    def __init__(self, net: PanoDepthNet, device: str | torch.device = "cpu") -> None:
        self.device = torch.device(device)
        self.net = net.to(self.device).eval()

    @property
    def config(self) -> PanoDepthConfig:
        return self.net.config

    @property
    def input_shape(self) -> tuple[int, int]:
        """The ERP ``(H, W)`` the network runs at (other sizes are resized to it and back)."""
        return self.config.height, self.config.width

    @torch.no_grad()
    def estimate(self, panorama: Panorama) -> Tensor:
        if not isinstance(panorama, Panorama):
            raise Fly360Error(
                f"panodepth: estimate() takes a fly360.perception.Panorama, got {type(panorama).__name__}"
            )
        rgb = panorama.rgb
        check_rgb(rgb)
        h, w = int(rgb.shape[2]), int(rgb.shape[3])
        c = self.config
        x = resize_rgb(rgb.to(self.device, torch.float32).clamp(0.0, 1.0), c.height, c.width)
        depth = self.net(x)
        return resize_depth(depth, h, w).to(rgb.device)


# ----- checkpoints -----
def save_network(net: PanoDepthNet, path: str | Path, **meta: Any) -> Path:
    """Write ``net`` to the directory ``path`` (created): ``model.safetensors`` + ``config.json``."""
    config = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "network": net.config.to_dict(),
        "parameters": net.num_parameters(),
        "package_version": __version__,
        "meta": meta,
    }
    return checkpoint_files.write_checkpoint(path, net, config, "panodepth")


def read_config(path: str | Path) -> dict[str, Any]:
    """The validated ``config.json`` of a panodepth checkpoint directory."""
    hint = "train one with `fly360 train-depth --out DIR` or use the shipped weights/panodepth"
    config = checkpoint_files.read_config(path, FORMAT, FORMAT_VERSION, "panodepth checkpoint", hint)
    if not isinstance(config.get("network"), dict):
        raise Fly360Error(f"panodepth checkpoint {Path(path) / CONFIG}: field 'network' missing or not an object")
    return config


def load_network(path: str | Path) -> PanoDepthNet:
    """Rebuild and load the network of a checkpoint directory (eval mode, CPU)."""
    config = read_config(path)
    root = Path(path)
    try:
        net = PanoDepthNet(PanoDepthConfig.from_dict(config["network"]))
    except (TypeError, ValueError) as exc:
        raise Fly360Error(f"panodepth checkpoint {root / CONFIG}: bad network options ({exc})") from None
    except Fly360Error as exc:
        raise Fly360Error(f"panodepth checkpoint {root / CONFIG}: {exc}") from None
    net.load_state_dict(checkpoint_files.read_weights(root, net.state_dict(), "panodepth checkpoint", "panodepth"))
    return net.eval()


def load_backend(checkpoint: str | Path | None = None, device: str | torch.device = "cpu") -> PanoDepthBackend:
    """The ``panodepth`` backend from a checkpoint directory (``None``: the shipped ``weights/panodepth``;
    a ``fly360 train-depth`` run directory stands for its ``checkpoint/``)."""
    path = DEFAULT_WEIGHTS if checkpoint is None else Path(checkpoint)
    if (path / "checkpoint" / CONFIG).is_file():
        path = path / "checkpoint"
    if checkpoint is None and not path.is_dir():
        raise Fly360Error(
            f"panodepth: no checkpoint given and the shipped weights are not at {path}: pass a directory "
            "written by `fly360 train-depth` (its checkpoint/ folder)"
        )
    return PanoDepthBackend(load_network(path), device)
