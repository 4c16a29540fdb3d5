"""Depth and RGB rendering of scene batches for every camera rig (numba CPU rasteriser, torch brute force)."""

from fly360.render.api import BACKENDS, RenderResult, render

__all__ = ["BACKENDS", "RenderResult", "render"]
