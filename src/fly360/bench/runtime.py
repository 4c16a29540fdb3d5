"""Runtime suite: per-step perception / decision / control-interface latency, like the paper's real-world table.

One trial per scenario (batch 1, torch on one thread) flies the full chain in closed loop: the camera (the
paper's two back-to-back fisheyes by default, rendered, not timed) -> **P** perception: stitching into the ERP
panorama, the depth backend, min-pool downsampling -> **D** decision: depth encoding and the policy step -> **C**
control interface: the velocity command turned into a MAVLink ``SET_POSITION_TARGET_LOCAL_NED`` message and
encoded to bytes with pymavlink (body-frame velocity, FLU -> FRD). Medians and means over the steps, in ms.
"""

from __future__ import annotations

import math
import statistics
import time
from pathlib import Path

import torch
from torch import Tensor

from fly360.bench.methods import PerceptionController, make_controller
from fly360.bench.protocol import Setting, run
from fly360.cameras import dual_fisheye_rig
from fly360.control import Controller, Situation
from fly360.errors import Fly360Error
from fly360.runs.folders import write_report
from fly360.tasks import TaskSpec

SCENARIOS = {  # the paper's two real-world scenarios, in the closest simulated settings
    "simple-hovering": TaskSpec("hover", "park", objects=3, speed=2.5),
    "challenging-chasing": TaskSpec("follow", "factory", speed=3.0),
}
# SET_POSITION_TARGET_LOCAL_NED type_mask: use vx, vy, vz only (ignore position, acceleration, yaw, yaw rate)
VELOCITY_ONLY = 1 | 2 | 4 | 64 | 128 | 256 | 1024 | 2048


class ControlInterface:
    """Heading-frame FLU velocity -> encoded MAVLink bytes (``MAV_FRAME_BODY_NED``: velocity in the yaw frame)."""

    def __init__(self, target_system: int = 1, target_component: int = 1) -> None:
        try:
            from pymavlink.dialects.v20 import common
        except ModuleNotFoundError:
            raise Fly360Error("the runtime suite's control interface needs pymavlink (pip install pymavlink)") from None
        self._m = common
        self.mav = common.MAVLink(None, srcSystem=255, srcComponent=190)
        self.target = (target_system, target_component)
        self.start = time.monotonic()

    def encode(self, u_flu: Tensor) -> bytes:
        vx, vy, vz = (float(x) for x in u_flu)
        if not all(math.isfinite(x) for x in (vx, vy, vz)):
            raise Fly360Error(f"refusing to encode a non-finite velocity command {(vx, vy, vz)}")
        ms = int((time.monotonic() - self.start) * 1e3) & 0xFFFFFFFF
        msg = self.mav.set_position_target_local_ned_encode(
            ms, *self.target, self._m.MAV_FRAME_BODY_NED, VELOCITY_ONLY, 0.0, 0.0, 0.0, vx, -vy, -vz,
            0.0, 0.0, 0.0, 0.0, 0.0,
        )  # fmt: skip
        return msg.pack(self.mav)


class RuntimeProbe:
    """Wraps the chain's controller and times the control interface on each step's command."""

    def __init__(self, inner: PerceptionController) -> None:
        self.inner, self.interface = inner, ControlInterface()
        self.control_ms: list[float] = []
        self.bytes_sent = 0

    def reset(self, batch_size: int, done: Tensor | None = None) -> None:
        self.inner.reset(batch_size, done)

    def act(self, situation: Situation) -> tuple[Tensor, Tensor]:
        u, v_hat = self.inner.act(situation)
        start = time.perf_counter()
        self.bytes_sent += len(self.interface.encode(u[0]))
        self.control_ms.append((time.perf_counter() - start) * 1e3)
        return u, v_hat


def _stats(values: list[float], skip: int) -> dict[str, float]:
    v = values[skip:] or values
    return {"median": statistics.median(v), "mean": statistics.fmean(v), "max": max(v), "steps": len(v)}


def measure_runtime(method: str, checkpoint: str | Path, *, depth: str, depth_checkpoint: str | Path | None = None,
                    depth_height: int | None = None, camera: str = "dual-fisheye", steps: int = 90, seed: int = 0,
                    fast: bool = True, warmup: int = 5) -> dict:  # fmt: skip
    """Time ``steps`` control steps of each scenario (the first ``warmup`` are left out of the figures)."""
    if steps <= warmup:
        raise Fly360Error(f"the runtime suite needs more than {warmup} steps, got {steps}")
    rows = []
    for name, spec in SCENARIOS.items():
        base = make_controller(method, checkpoint, seed=seed, fast=fast, depth=depth, depth_checkpoint=depth_checkpoint,
                               depth_height=depth_height)  # fmt: skip
        if not isinstance(base, PerceptionController):
            raise Fly360Error("the runtime suite needs a learned ERP policy (--method, --checkpoint) and --depth")
        ctl = base
        if camera == "dual-fisheye":  # the paper's platform: perception includes stitching the two fisheyes
            h = base.chain.height
            rig = dual_fisheye_rig(2 * h)
            ctl = PerceptionController(base.inner, base.backend, h, timing=True, camera=rig)
        elif camera == "erp":
            ctl.timing = True
        else:
            raise Fly360Error(f"runtime camera must be 'dual-fisheye' or 'erp', got {camera!r}")
        probe = RuntimeProbe(ctl)
        setting = Setting(spec, method, str(checkpoint), trials=1, seed=seed, fast_policy=fast, depth=depth,
                          depth_checkpoint=None if depth_checkpoint is None else str(depth_checkpoint))  # fmt: skip
        controller: Controller = probe
        run(setting, controller, duration=steps / 15.0)
        rows.append({"scenario": name, "setting": setting.describe(), "camera": camera,
                     "panorama": [ctl.chain.height, 2 * ctl.chain.height],
                     "render_ms": _stats(ctl.times["render"], warmup),
                     "p_ms": _stats(ctl.times["perception"], warmup),
                     "d_ms": _stats(ctl.times["decision"], warmup),
                     "c_ms": _stats(probe.control_ms, warmup),
                     "mavlink_bytes_per_step": probe.bytes_sent / max(len(probe.control_ms), 1)})  # fmt: skip
    return {"method": method, "checkpoint": str(checkpoint), "depth": depth, "depth_checkpoint": depth_checkpoint,
            "threads": torch.get_num_threads(), "steps": steps, "warmup": warmup, "rows": rows}  # fmt: skip


def _paper_rows() -> dict[str, dict[str, str]]:
    from fly360.bench.tables import read_paper

    return {r["scenario"]: r for r in read_paper("real-world")}


def runtime_table(doc: dict) -> str:
    paper = _paper_rows()
    out = [f"Runtime of `{doc['method']}` with depth `{doc['depth']}` (median ms per step, batch 1, torch on 1 thread; "
           "paper: its real-world platform)\n",
           "| scenario | camera -> panorama | P (ms) | D (ms) | C (ms) | paper P / D / C (ms) |",
           "|---|---|---|---|---|---|"]  # fmt: skip
    for r in doc["rows"]:
        p = paper.get(r["scenario"])
        ref = f"{p['p_ms']} / {p['d_ms']} / {p['c_ms']}" if p else "-"
        pano = f"{r['camera']} -> {r['panorama'][0]}x{r['panorama'][1]}"
        out.append(f"| {r['scenario']} | {pano} | {r['p_ms']['median']:.2f} | {r['d_ms']['median']:.2f} | "
                   f"{r['c_ms']['median']:.3f} | {ref} |")  # fmt: skip
    return "\n".join(out) + "\n"


def write_runtime(doc: dict, out: str | Path) -> Path:
    """``OUT/runtime.md`` and ``OUT/runtime.json``; returns the JSON path."""
    return write_report(out, "runtime", runtime_table(doc), doc)
