"""Perception: camera images to the policy's metric ERP depth (stitching, depth backends, downsampling)."""

from fly360.perception.backends import BACKENDS, backend_input_shape, make_backend
from fly360.perception.base import DepthBackend, Panorama, check_rgb
from fly360.perception.chain import DepthChain
from fly360.perception.downsample import downsample_depth
from fly360.perception.panorama import Stitcher, stitch_depth, stitch_rgb, stitcher

__all__ = [
    "BACKENDS",
    "DepthBackend",
    "DepthChain",
    "Panorama",
    "Stitcher",
    "backend_input_shape",
    "check_rgb",
    "downsample_depth",
    "make_backend",
    "stitch_depth",
    "stitch_rgb",
    "stitcher",
]
