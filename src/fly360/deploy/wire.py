"""The SITL's frame stream: raw bytes behind a small fixed header, over a local TCP socket (no pickle).

One message = header + RGB + optional depth::

    header  <4s B B H I d d H H H H I   (40 bytes, little-endian)
            magic b"F36F", version 1, flags (bit 0: depth present), views V, sequence number,
            capture time (sender's time.time(), s), simulated time (s), image H, W, depth H, W, payload bytes
    rgb     uint8 (V, H, W, 3)          the rig's images (dual-fisheye: front then back)
    depth   float32 (depth H, depth W)  truth ERP radial distance in metres (for the oracle backend)

A reader that sees a wrong magic, version or size drops the connection and reconnects: a stream that went
out of step never turns into a wrong image.
"""

from __future__ import annotations

import socket
import struct
from dataclasses import dataclass

import numpy as np

from fly360.errors import Fly360Error

MAGIC, VERSION = b"F36F", 1
HEADER = struct.Struct("<4sBBHIddHHHHI")
FLAG_DEPTH = 1
MAX_SIDE = 4096
MAX_VIEWS = 6


@dataclass(frozen=True)
class WireFrame:
    seq: int
    stamp: float  # sender's wall clock at capture
    sim_time: float
    rgb: np.ndarray  # (V, H, W, 3) uint8
    depth: np.ndarray | None  # (h, w) float32 metres


def encode(frame: WireFrame) -> bytes:
    rgb = np.ascontiguousarray(frame.rgb, dtype=np.uint8)
    if rgb.ndim != 4 or rgb.shape[-1] != 3:
        raise Fly360Error(f"frame rgb must be (V, H, W, 3) uint8, got {rgb.shape}")
    v, h, w, _ = rgb.shape
    depth = None if frame.depth is None else np.ascontiguousarray(frame.depth, dtype=np.float32)
    dh, dw = (0, 0) if depth is None else depth.shape
    payload = rgb.tobytes() + (b"" if depth is None else depth.tobytes())
    head = HEADER.pack(MAGIC, VERSION, FLAG_DEPTH if depth is not None else 0, v, frame.seq & 0xFFFFFFFF,
                       frame.stamp, frame.sim_time, h, w, dh, dw, len(payload))  # fmt: skip
    return head + payload


def parse_header(data: bytes) -> tuple[int, int, int, int, float, float, int, int, int, int, int]:
    """Validated header fields ``(flags, views, seq, ...)``; raises :class:`ValueError` on anything malformed."""
    magic, version, flags, v, seq, stamp, sim_time, h, w, dh, dw, size = HEADER.unpack(data)
    if magic != MAGIC or version != VERSION:
        raise ValueError(f"not a fly360 frame header (magic {magic!r}, version {version})")
    if not (1 <= v <= MAX_VIEWS and 1 <= h <= MAX_SIDE and 1 <= w <= MAX_SIDE):
        raise ValueError(f"frame size out of range: {v} views of {h}x{w}")
    has_depth = bool(flags & FLAG_DEPTH)
    if has_depth and not (1 <= dh <= MAX_SIDE and 1 <= dw <= MAX_SIDE):
        raise ValueError(f"depth size out of range: {dh}x{dw}")
    expected = v * h * w * 3 + (dh * dw * 4 if has_depth else 0)
    if size != expected:
        raise ValueError(f"payload of {size} bytes, header implies {expected}")
    return flags, v, seq, h, w, dh, dw, size, stamp, sim_time, has_depth


def _read_exact(sock: socket.socket, n: int) -> bytes:
    buf = bytearray()
    while len(buf) < n:
        chunk = sock.recv(n - len(buf))
        if not chunk:
            raise ConnectionError("frame stream closed")
        buf.extend(chunk)
    return bytes(buf)


def read_frame(sock: socket.socket) -> WireFrame:
    """Read one whole message (blocking); :class:`ValueError` / :class:`ConnectionError` when it is not one."""
    _, v, seq, h, w, dh, dw, size, stamp, sim_time, has_depth = parse_header(_read_exact(sock, HEADER.size))
    payload = _read_exact(sock, size)
    n_rgb = v * h * w * 3
    rgb = np.frombuffer(payload, np.uint8, n_rgb).reshape(v, h, w, 3)
    depth = np.frombuffer(payload, np.float32, dh * dw, offset=n_rgb).reshape(dh, dw) if has_depth else None
    if depth is not None and not np.all(np.isfinite(depth)):
        raise ValueError("depth holds non-finite values")
    return WireFrame(seq, stamp, sim_time, rgb, depth)
