"""What the vehicle should do: a goal position (hover here, follow a position stream, fly a path) and a yaw.

Goals are world ENU positions in the autopilot's local frame (LOCAL_POSITION_NED turned into ENU). The policy
sees them the way it was trained: ``goal - p`` clipped to the max speed, in the heading frame.

* ``hover``            hold the position where the runtime took over (``hover:X,Y,Z`` for a given point)
* ``path:FILE.json``   a JSON list of ``[x, y, z]`` waypoints; the goal moves along it at ``path_speed``
* ``follow:PORT``      UDP datagrams on ``127.0.0.1:PORT``, each JSON ``{"p": [x, y, z]}`` or text ``"x y z"``:
                       a target's position; the goal is target + ``offset``

Yaw commands: ``hold`` (the heading at take-over), a number (degrees, ENU: 0 = east/+x, 90 = north/+y),
``face:X,Y`` (look at a point), ``target`` (look at the follow target, or along the path).
"""

from __future__ import annotations

import json
import math
import socket
import threading
from pathlib import Path

import numpy as np
import torch

from fly360.errors import Fly360Error
from fly360.tasks.paths import PathBatch


def _floats(text: str, n: int, what: str) -> np.ndarray:
    try:
        vals = [float(x) for x in text.split(",")]
    except ValueError:
        vals = []
    if len(vals) != n or not all(map(math.isfinite, vals)):
        raise Fly360Error(f"{what}: expected {n} comma-separated numbers, got {text!r}")
    return np.array(vals)


class Goal:
    """Base: ``start`` when the runtime takes over; ``position`` each cycle; ``target`` for the yaw."""

    def start(self, p: np.ndarray, now: float) -> None:
        self.origin, self.t0 = np.asarray(p, np.float64).copy(), now

    def position(self, now: float) -> np.ndarray:
        return self.origin

    def target(self, now: float) -> np.ndarray | None:
        return None

    def close(self) -> None:
        pass


class HoverGoal(Goal):
    def __init__(self, point: np.ndarray | None = None) -> None:
        self.point = None if point is None else np.asarray(point, np.float64)

    def position(self, now: float) -> np.ndarray:
        return self.origin if self.point is None else self.point


class PathGoal(Goal):
    """A carrot moving along a polyline at ``speed`` from its first vertex (clamped at the end)."""

    def __init__(self, points: np.ndarray, speed: float, closed: bool = False) -> None:
        pts = np.asarray(points, np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 1 or not np.all(np.isfinite(pts)):
            raise Fly360Error("a path must be a non-empty list of finite [x, y, z] waypoints")
        if not speed > 0:
            raise Fly360Error(f"--path-speed must be positive, got {speed}")
        self.path, self.speed = PathBatch.from_polylines([pts], [closed]), float(speed)

    def _at(self, now: float, lead: float = 0.0) -> np.ndarray:
        s = torch.tensor([self.speed * (now - self.t0) + lead], dtype=torch.float64)
        return self.path.at(s)[0][0].numpy()

    def position(self, now: float) -> np.ndarray:
        return self._at(now)

    def target(self, now: float) -> np.ndarray | None:
        return self._at(now, 2.0)  # look along the path, 2 m ahead


class StreamGoal(Goal):
    """Target positions from UDP datagrams (see the module docstring); before the first one, hover."""

    def __init__(self, port: int, offset: np.ndarray | None = None, host: str = "127.0.0.1") -> None:
        self.offset = np.zeros(3) if offset is None else np.asarray(offset, np.float64)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, int(port)))
        except OSError as exc:
            raise Fly360Error(f"--goal follow:{port}: cannot listen on UDP {host}:{port} ({exc})") from None
        self.sock.settimeout(0.1)
        self.port = self.sock.getsockname()[1]
        self.latest: np.ndarray | None = None
        self.rejected = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._receive, name="goal-stream", daemon=True)
        self._thread.start()

    def _receive(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(2048)
            except (TimeoutError, OSError):
                continue
            p = parse_position(data)
            if p is None:
                self.rejected += 1
            else:
                self.latest = p

    def position(self, now: float) -> np.ndarray:
        return self.origin if self.latest is None else self.latest + self.offset

    def target(self, now: float) -> np.ndarray | None:
        return self.latest

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.sock.close()


def parse_position(data: bytes) -> np.ndarray | None:
    """A datagram -> finite ``(3,)`` position, or None when it is not one."""
    try:
        text = data.decode("utf-8").strip()
        if text.startswith("{"):
            vals = json.loads(text)["p"]
        else:
            vals = text.replace(",", " ").split()
        p = np.array([float(x) for x in vals], np.float64)
    except (UnicodeDecodeError, ValueError, KeyError, TypeError, json.JSONDecodeError):
        return None
    return p if p.shape == (3,) and np.all(np.isfinite(p)) else None


def parse_goal(text: str, *, path_speed: float = 1.0, offset: np.ndarray | None = None) -> Goal:
    kind, _, rest = text.partition(":")
    if kind == "hover":
        return HoverGoal(_floats(rest, 3, "--goal hover:X,Y,Z") if rest else None)
    if kind == "path":
        path = Path(rest)
        if not path.is_file():
            raise Fly360Error(f"--goal path:FILE: {path} not found (a JSON list of [x, y, z] waypoints)")
        try:
            points = np.array(json.loads(path.read_text()), np.float64)
        except (json.JSONDecodeError, ValueError, TypeError) as exc:
            raise Fly360Error(f"--goal {text!r}: not a JSON list of [x, y, z] waypoints ({exc})") from None
        return PathGoal(points, path_speed)
    if kind == "follow":
        if not rest.isdigit():
            raise Fly360Error(f"--goal {text!r}: expected follow:PORT (UDP port for target positions)")
        return StreamGoal(int(rest), offset)
    raise Fly360Error(f"--goal {text!r}: expected hover, hover:X,Y,Z, path:FILE.json or follow:PORT")


class Yaw:
    """The yaw setpoint (ENU radians) from a ``--yaw`` string (see the module docstring)."""

    def __init__(self, text: str = "hold") -> None:
        self.text, self.kind = text, text.partition(":")[0]
        self.fixed: float | None = None
        self.point: np.ndarray | None = None
        if self.kind == "face":
            self.point = _floats(text.partition(":")[2], 2, "--yaw face:X,Y")
        elif self.kind not in ("hold", "target"):
            try:
                self.fixed = math.radians(float(text))
            except ValueError:
                raise Fly360Error(f"--yaw {text!r}: expected hold, target, face:X,Y or a heading in degrees") from None
            self.kind = "fixed"
        self.held = 0.0

    def start(self, yaw_now: float) -> None:
        self.held = float(yaw_now)

    def command(self, p: np.ndarray, target: np.ndarray | None) -> float:
        look = self.point if self.kind == "face" else target if self.kind == "target" else None
        if look is not None:
            d = np.asarray(look[:2]) - p[:2]
            if float(np.hypot(*d)) > 0.3:  # closer than that the bearing is noise: keep the last heading
                self.held = math.atan2(d[1], d[0])
            return self.held
        return self.fixed if self.fixed is not None else self.held
