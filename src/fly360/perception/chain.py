"""The perception chain a policy runs behind: camera images -> ERP panorama -> metric depth -> policy-sized depth.

``DepthChain`` glues the parts together the same way for the benchmark and for deployment: stitch the rig's
images into an ERP panorama (skipped when the camera already delivers ERP), run the depth backend at the
panorama's resolution, and min-pool the estimate down to the policy's ERP input (keeping thin obstacles; see
:mod:`fly360.perception.downsample`). Metric throughout, never normalised per frame.
"""

from __future__ import annotations

from torch import Tensor

from fly360.cameras import Rig
from fly360.errors import Fly360Error
from fly360.perception.base import DepthBackend, Panorama
from fly360.perception.downsample import Pool, downsample_depth
from fly360.perception.panorama import stitcher


class DepthChain:
    """``backend`` between a camera and a policy that wants ``out_shape`` ``(h, w)`` ERP depth.

    ``source_rig``: the camera rig whose images come in (e.g. ``dual_fisheye_rig``), or ``None`` for ERP images.
    ``height``: the panorama height the backend runs at (stitched panoramas are made at this size; ERP input
    must have it), a multiple of ``h``.
    """

    def __init__(self, backend: DepthBackend, out_shape: tuple[int, int] = (64, 128), *, height: int | None = None,
                 source_rig: Rig | None = None, pool: Pool = "min", q: float = 0.05,
                 max_range: float = 30.0) -> None:  # fmt: skip
        h, w = out_shape
        if w != 2 * h:
            raise Fly360Error(f"the perception chain feeds ERP policies (W = 2 H); got a {h}x{w} policy input")
        self.height = h if height is None else int(height)
        if self.height < h or self.height % h:
            raise Fly360Error(
                f"the depth backend's panorama height {self.height} must be a multiple of the policy's {h} "
                "(min-pooling keeps whole blocks); choose e.g. "
                f"{h} or {2 * h}"
            )
        self.backend, self.out_shape, self.pool, self.q = backend, (h, w), pool, q
        self.source_rig, self.max_range = source_rig, float(max_range)
        self.last_panorama: Panorama | None = None
        self.last_estimate: Tensor | None = None

    def panorama(self, rgb: Tensor, depth: Tensor | None = None) -> Panorama:
        """The backend's input from camera images: ERP ``(B, 3, H, W)`` or, with a source rig, ``(B, V, H, W, 3)``
        colour (and the simulator's truth depth in the same layout without the colour axis, for ``oracle``)."""
        if self.source_rig is not None:
            st = stitcher(self.source_rig, self.height)
            rgb = st.rgb(rgb)
            depth = None if depth is None else st.depth(depth, max_range=self.max_range)
        elif rgb.dim() == 4 and rgb.shape[2] != self.height:
            raise Fly360Error(f"ERP input must be {self.height} rows high for this chain, got {tuple(rgb.shape)}")
        return Panorama(rgb, depth)

    def __call__(self, rgb: Tensor, depth: Tensor | None = None) -> Tensor:
        """Policy depth ``(B, 1, h, w)`` metres."""
        pano = self.panorama(rgb, depth)
        est = self.backend.estimate(pano)
        self.last_panorama, self.last_estimate = pano, est
        return downsample_depth(est, *self.out_shape, pool=self.pool, q=self.q).unsqueeze(1)
