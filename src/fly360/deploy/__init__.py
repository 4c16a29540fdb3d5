"""Deployment runtime: fly a policy on a flight controller over MAVLink, and a simulated vehicle to test it.

Modules: ``frames`` (FLU/FRD, ENU/NED conversions), ``mavlink`` (telemetry in, setpoints out), ``safety``
(deadlines, clamps, geofence, mode gate), ``sources`` (cameras, video, folders, the SITL's frame socket),
``wire`` (the frame socket's format), ``perception`` (frame -> depth adapter), ``goals`` (hover, path, follow,
yaw), ``runtime`` (the loop), ``log`` (fly logs and their plot), ``sitl`` (the simulated vehicle),
``mavsdk_link`` (optional MAVSDK sender), ``cli`` (``fly360 fly``, ``fly360 sitl``). See docs/deployment.md.
"""
