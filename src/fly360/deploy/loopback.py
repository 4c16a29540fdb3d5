"""The whole deployment loop against the simulated vehicle in one process: real MAVLink and frames on loopback.

``fly360 sitl`` in one terminal and ``fly360 fly`` in another do the same; one process with two threads keeps
real time on a loaded machine where two separately scheduled processes may not (the SITL benchmark, the
end-to-end tests).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from fly360.deploy.goals import HoverGoal, Yaw
from fly360.deploy.log import FlyLog
from fly360.deploy.mavlink import MavlinkLink
from fly360.deploy.perception import Perception
from fly360.deploy.runtime import Decision, FlightLoop, FlyConfig
from fly360.deploy.sitl import Sitl, SitlConfig
from fly360.deploy.sources import open_source
from fly360.policies import Policy

During = Callable[[Sitl, MavlinkLink, FlightLoop], None]


def hover_in_sitl(
    policy: Policy, sitl: SitlConfig, fly: FlyConfig, log_path: str | Path, during: During | None = None
) -> tuple[dict[str, int], Sitl]:
    """Hold the start point with ``policy`` (oracle depth, heading held) for ``fly.duration`` s.

    The vehicle listens on free ports (``sitl``'s ports are replaced); ``during(sitl, link, loop)`` runs in a
    thread meanwhile (fault injection). Returns the loop's cycle counts and the stopped vehicle (``.stats``).
    """
    link = MavlinkLink("udpin:127.0.0.1:0")
    vehicle = Sitl(replace(sitl, port=link.local_port, frame_port=0)).start()
    source = open_source(f"sitl:127.0.0.1:{vehicle.frame_port}")
    log = FlyLog(Path(log_path))
    perception = Perception("oracle", policy.spec.height, policy.spec.width)
    loop = FlightLoop(link, source, perception, Decision(policy, 2.0, 0.2), HoverGoal(), Yaw("hold"), fly, log)
    helper = threading.Thread(target=during, args=(vehicle, link, loop), daemon=True) if during else None
    if helper:
        helper.start()
    try:
        counts = loop.run()
    finally:
        log.close()
        source.close()
        link.close()
        vehicle.stop()
        if helper:
            helper.join(timeout=5)
    return counts, vehicle
