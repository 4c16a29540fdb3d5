"""Panorama sources: where the camera images come from (two fisheye cameras, a video, a folder, the SITL).

Every source runs a reader thread and keeps only the newest frame, stamped with its arrival time
(``time.monotonic``) so the runtime can tell a stalled camera from a fresh one. Source strings (``--camera``):

* ``sitl:HOST:PORT``   the frame socket of ``fly360 sitl`` (dual-fisheye RGB + truth ERP depth; see ``wire``)
* ``camera:0,1``       two OpenCV camera indices (front, back fisheye); ``camera:0`` = one side-by-side device
* ``video:FILE``       a video file of side-by-side frames, played in real time (OpenCV)
* ``dir:PATH``         a folder of frames in name order, played at ``fps``: images (PNG/JPG, side-by-side) or
                       ``.npz`` files with ``rgb`` ``(V, H, W, 3)`` uint8 and optional ``depth`` ``(h, w)`` metres

Side-by-side images are ``(H, 2H, 3)``: with ``layout="dual-fisheye"`` the left half is the front fisheye and
the right half the back one; with ``layout="erp"`` the image is already an ERP panorama.
When a video or folder ends, no new frames arrive: the runtime's frame deadline then holds the vehicle.
"""

from __future__ import annotations

import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fly360.deploy import wire
from fly360.errors import Fly360Error

LAYOUTS = ("dual-fisheye", "erp")


@dataclass(frozen=True)
class Frame:
    seq: int
    received: float  # time.monotonic() at arrival
    rgb: np.ndarray  # (V, H, W, 3) uint8; V = 2 (front, back) for dual-fisheye, 1 for ERP
    layout: str
    stamp: float | None = None  # capture time on the source's clock (s), when it sends one
    depth: np.ndarray | None = None  # (h, w) float32 truth ERP distance (SITL and recorded frames only)


def split_side_by_side(image: np.ndarray, layout: str) -> np.ndarray:
    """``(H, W, 3)`` image -> ``(V, h, w, 3)``: two square halves for dual-fisheye, one ERP view otherwise."""
    img = np.asarray(image)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, -1)
    if img.ndim != 3 or img.shape[-1] not in (3, 4):
        raise Fly360Error(f"a camera frame must be an (H, W, 3) image, got shape {img.shape}")
    img = img[..., :3]
    h, w = img.shape[:2]
    if w != 2 * h:
        raise Fly360Error(f"a {layout} frame must be twice as wide as high (side by side / ERP), got {h}x{w}")
    if img.dtype != np.uint8:
        img = np.clip(np.rint(img.astype(np.float64) * (255.0 if img.max() <= 1.0 else 1.0)), 0, 255).astype(np.uint8)
    if layout == "erp":
        return img[None]
    return np.stack([img[:, :h], img[:, h:]])


class Source:
    """Base: a reader thread calling :meth:`_produce` until closed; :meth:`latest` returns the newest frame."""

    layout = "dual-fisheye"

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._frame: Frame | None = None
        self._seq = 0
        self._stop = threading.Event()
        self.errors = 0
        self._thread = threading.Thread(target=self._loop, name=f"{type(self).__name__}", daemon=True)

    def start(self) -> Source:
        self._thread.start()
        return self

    def latest(self) -> Frame | None:
        with self._lock:
            return self._frame

    def _publish(self, rgb: np.ndarray, depth: np.ndarray | None = None, stamp: float | None = None,
                 seq: int | None = None) -> None:  # fmt: skip
        self._seq = self._seq + 1 if seq is None else seq
        frame = Frame(self._seq, time.monotonic(), rgb, self.layout, stamp, depth)
        with self._lock:
            self._frame = frame

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                if not self._produce():
                    return
            except Exception:  # a bad frame or a dropped connection: count it and carry on
                self.errors += 1
                self._stop.wait(0.1)

    def _produce(self) -> bool:
        """Deliver (at most) one frame; return False when the source is exhausted."""
        raise NotImplementedError

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)


class SocketSource(Source):
    """Frames from ``fly360 sitl`` over TCP (reconnects when the stream breaks or goes out of step)."""

    def __init__(self, host: str, port: int) -> None:
        super().__init__()
        self.host, self.port = host, int(port)
        self._sock: socket.socket | None = None

    def _produce(self) -> bool:
        if self._sock is None:
            try:
                self._sock = socket.create_connection((self.host, self.port), timeout=0.5)
            except OSError:
                self._stop.wait(0.1)
                return True
            self._sock.settimeout(0.5)
        try:
            msg = wire.read_frame(self._sock)
        except TimeoutError:
            return True  # the camera stalled: keep the last frame, the runtime's deadline decides
        except (OSError, ValueError, ConnectionError):
            self.errors += 1
            self._sock.close()
            self._sock = None
            return True
        self._publish(msg.rgb, msg.depth, msg.stamp, msg.seq)
        return True

    def close(self) -> None:
        super().close()
        if self._sock is not None:
            self._sock.close()


class DirectorySource(Source):
    """A folder of frames played at ``fps`` (once, or looping)."""

    SUFFIXES = (".png", ".jpg", ".jpeg", ".npz")

    def __init__(self, path: str | Path, fps: float = 15.0, layout: str = "dual-fisheye", loop: bool = False) -> None:
        super().__init__()
        self.layout = layout
        self.files = sorted(p for p in Path(path).iterdir() if p.suffix.lower() in self.SUFFIXES)
        if not self.files:
            raise Fly360Error(f"{path}: no frames (expected {', '.join(self.SUFFIXES)} files)")
        self.period, self.loop, self._i = 1.0 / fps, loop, 0

    def _produce(self) -> bool:
        if self._i >= len(self.files):
            if not self.loop:
                return False
            self._i = 0
        rgb, depth = load_frame_file(self.files[self._i], self.layout)
        self._i += 1
        self._publish(rgb, depth, time.time())
        self._stop.wait(self.period)
        return True


def load_frame_file(path: Path, layout: str) -> tuple[np.ndarray, np.ndarray | None]:
    """One stored frame: an image (side by side) or an ``.npz`` with ``rgb`` and optional ``depth``."""
    if path.suffix.lower() == ".npz":
        with np.load(path, allow_pickle=False) as z:
            if "rgb" not in z.files:
                raise Fly360Error(f"{path}: an .npz frame needs an 'rgb' array (V, H, W, 3) uint8")
            rgb = np.asarray(z["rgb"], np.uint8)
            depth = np.asarray(z["depth"], np.float32) if "depth" in z.files else None
        if rgb.ndim == 3:
            rgb = split_side_by_side(rgb, layout)
        return rgb, depth
    import imageio.v3 as iio

    return split_side_by_side(iio.imread(path), layout), None


def _cv2():
    try:
        import cv2
    except ImportError:
        raise Fly360Error(
            "camera and video sources need OpenCV: pip install 'fly360[camera]' (opencv-python-headless)"
        ) from None
    return cv2


class VideoSource(Source):
    """A video file of side-by-side frames (OpenCV), played at its own frame rate (or ``fps``)."""

    def __init__(self, path: str | Path, fps: float | None = None, layout: str = "dual-fisheye") -> None:
        super().__init__()
        cv2 = _cv2()
        self.layout = layout
        if not Path(path).is_file():
            raise Fly360Error(f"video {path} not found")
        self.cap = cv2.VideoCapture(str(path))
        if not self.cap.isOpened():
            raise Fly360Error(f"OpenCV cannot open video {path}")
        rate = fps or self.cap.get(cv2.CAP_PROP_FPS) or 15.0
        self.period, self._cv2 = 1.0 / rate, cv2

    def _produce(self) -> bool:
        ok, bgr = self.cap.read()
        if not ok:
            return False
        self._publish(split_side_by_side(self._cv2.cvtColor(bgr, self._cv2.COLOR_BGR2RGB), self.layout))
        self._stop.wait(self.period)
        return True

    def close(self) -> None:
        super().close()
        self.cap.release()


class CameraSource(Source):
    """Live cameras through OpenCV: two indices (front, back fisheye) or one side-by-side device."""

    def __init__(self, indices: list[int], size: int | None = None) -> None:
        super().__init__()
        cv2 = _cv2()
        self._cv2, self.size = cv2, size
        self.caps = [cv2.VideoCapture(i) for i in indices]
        for i, cap in zip(indices, self.caps, strict=True):
            if not cap.isOpened():
                raise Fly360Error(f"OpenCV cannot open camera index {i} (is it connected? try v4l2-ctl --list-devices)")

    def _produce(self) -> bool:
        cv2 = self._cv2
        grabbed = [cap.grab() for cap in self.caps]  # grab both first so the two exposures are close in time
        if not all(grabbed):
            self.errors += 1
            self._stop.wait(0.05)
            return True
        images = [cv2.cvtColor(cap.retrieve()[1], cv2.COLOR_BGR2RGB) for cap in self.caps]
        if len(images) == 1:
            rgb = split_side_by_side(images[0], self.layout)
        else:
            side = self.size or min(min(im.shape[:2]) for im in images)
            rgb = np.stack([cv2.resize(_centre_square(im), (side, side)) for im in images])
        self._publish(rgb)
        return True

    def close(self) -> None:
        super().close()
        for cap in self.caps:
            cap.release()


def _centre_square(img: np.ndarray) -> np.ndarray:
    h, w = img.shape[:2]
    s = min(h, w)
    return img[(h - s) // 2 : (h - s) // 2 + s, (w - s) // 2 : (w - s) // 2 + s]


def open_source(spec: str, *, layout: str = "dual-fisheye", fps: float = 15.0) -> Source:
    """Parse a ``--camera`` string (see the module docstring) and start the source."""
    if layout not in LAYOUTS:
        raise Fly360Error(f"--layout must be one of {', '.join(LAYOUTS)}, got {layout!r}")
    kind, _, rest = spec.partition(":")
    if kind in ("sitl", "tcp"):
        host, _, port = rest.rpartition(":")
        if not port.isdigit():
            raise Fly360Error(f"--camera {spec!r}: expected sitl:HOST:PORT, e.g. sitl:127.0.0.1:14660")
        return SocketSource(host or "127.0.0.1", int(port)).start()
    if kind == "camera":
        try:
            indices = [int(x) for x in rest.split(",")]
        except ValueError:
            indices = []
        if not 1 <= len(indices) <= 2:
            raise Fly360Error(f"--camera {spec!r}: expected camera:FRONT,BACK or camera:INDEX (OpenCV indices)")
        source: Source = CameraSource(indices)
        source.layout = layout
        return source.start()
    if kind == "video":
        return VideoSource(rest, layout=layout).start()
    if kind == "dir":
        if not Path(rest).is_dir():
            raise Fly360Error(f"--camera {spec!r}: {rest} is not a folder")
        return DirectorySource(rest, fps, layout).start()
    raise Fly360Error(f"--camera {spec!r}: expected sitl:HOST:PORT, camera:FRONT,BACK, video:FILE or dir:PATH")
