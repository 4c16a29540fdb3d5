"""Moving obstacles driven by a task: spheres added to a scene batch and launched at a point.

Training episodes and the benchmark's hover / film tasks both throw spheres at the drone; they share these
functions. Launched spheres live in extra sphere slots of the :class:`SceneBatch` (``add_spheres`` returns
their slot indices); a task re-aims them with ``set_spheres`` whenever it wants (e.g. after they fly past).
"""

from __future__ import annotations

import math
from dataclasses import replace

import torch
from torch import Tensor

from fly360.errors import Fly360Error
from fly360.scene.materials import material_id
from fly360.scene.primitives import PAD_POSITION, SceneBatch


def add_spheres(
    scenes: SceneBatch, count: int, radius: float | Tensor, material: str = "paint-red"
) -> tuple[SceneBatch, Tensor]:
    """Append ``count`` spheres per environment (parked far away, at rest) right after each scene's own.

    Returns the new batch and the ``(B, count)`` slot indices of the added spheres.
    """
    if count < 0:
        raise Fly360Error(f"add_spheres: count must be >= 0, got {count}")
    b, dev = scenes.batch_size, scenes.device
    old_n = scenes.sphere_radius.shape[1]
    new_n = max(old_n, int(scenes.sphere_count.max()) + count, 1)
    pad = new_n - old_n

    def grow(x: Tensor, fill: float) -> Tensor:
        extra = torch.full((b, pad, *x.shape[2:]), fill, dtype=x.dtype, device=dev)
        return torch.cat([x, extra], 1)

    slots = scenes.sphere_count[:, None] + torch.arange(count, device=dev)[None, :]
    rows = torch.arange(b, device=dev)[:, None].expand_as(slots)
    radius = torch.as_tensor(radius, dtype=scenes.sphere_radius.dtype, device=dev).expand(b, count)
    if bool((radius <= 0).any()):
        raise Fly360Error("add_spheres: radius must be positive")
    radii = grow(scenes.sphere_radius, 0.0)
    radii[rows, slots] = radius
    mats = grow(scenes.sphere_material, 0)
    mats[rows, slots] = material_id(material)
    out = replace(
        scenes,
        sphere_center=grow(scenes.sphere_center, PAD_POSITION),
        sphere_radius=radii,
        sphere_velocity=grow(scenes.sphere_velocity, 0.0),
        sphere_material=mats,
        sphere_count=scenes.sphere_count + count,
    )
    return out, slots


def set_spheres(
    scenes: SceneBatch, slots: Tensor, *, center: Tensor | None = None, velocity: Tensor | None = None,
    where: Tensor | None = None,
) -> SceneBatch:  # fmt: skip
    """Overwrite centre and/or velocity ``(B, K, 3)`` of the spheres at ``slots`` ``(B, K)``.

    ``where`` ``(B, K)`` bool limits the update to some of them (others keep their values).
    """
    rows = torch.arange(slots.shape[0], device=slots.device)[:, None].expand_as(slots)
    changes = {}
    for name, value in (("sphere_center", center), ("sphere_velocity", velocity)):
        if value is None:
            continue
        current = getattr(scenes, name)
        old = current[rows, slots]
        new = value.to(current.dtype) if where is None else torch.where(where[..., None], value.to(current.dtype), old)
        updated = current.clone()
        updated[rows, slots] = new
        changes[name] = updated
    return replace(scenes, **changes)


THROW_ELEVATION_BAND = (-20.0, 45.0)  # degrees: the default band throws come from (training and validation)


def random_directions(
    shape: tuple[int, ...], *, min_elevation_deg: float = THROW_ELEVATION_BAND[0],
    max_elevation_deg: float = THROW_ELEVATION_BAND[1],
    generator: torch.Generator | None = None, dtype: torch.dtype = torch.float32, device: str | torch.device = "cpu",
) -> Tensor:  # fmt: skip
    """Unit vectors ``shape + (3,)`` uniform in azimuth and uniform on the sphere within an elevation band."""
    if not -90.0 <= min_elevation_deg <= max_elevation_deg <= 90.0:
        raise Fly360Error(
            f"elevation band must satisfy -90 <= min <= max <= 90, got {min_elevation_deg}, {max_elevation_deg}"
        )
    kw = {"generator": generator, "dtype": dtype, "device": device}
    azimuth = 2 * math.pi * torch.rand(shape, **kw)
    z_lo, z_hi = math.sin(math.radians(min_elevation_deg)), math.sin(math.radians(max_elevation_deg))
    z = z_lo + (z_hi - z_lo) * torch.rand(shape, **kw)  # uniform in z = uniform area on the sphere
    r = torch.sqrt((1 - z * z).clamp_min(0))
    return torch.stack([r * torch.cos(azimuth), r * torch.sin(azimuth), z], -1)


def launch_toward(
    target: Tensor, directions: Tensor, speed: float | Tensor, distance: float | Tensor,
    target_velocity: Tensor | None = None,
) -> tuple[Tensor, Tensor]:  # fmt: skip
    """Start points and velocities of obstacles thrown at ``target`` ``(B, 3)`` from ``directions`` ``(B, K, 3)``.

    Each obstacle starts ``distance`` away along its direction and flies straight at the target with ``speed``.
    With ``target_velocity`` ``(B, 3)`` it aims where a target moving at constant velocity will be (intercept
    course), so a moving drone is threatened as much as a hovering one.
    """
    kw = {"dtype": target.dtype, "device": target.device}
    speed = torch.as_tensor(speed, **kw).expand(directions.shape[:-1])[..., None]
    distance = torch.as_tensor(distance, **kw).expand(directions.shape[:-1])[..., None]
    if bool((speed <= 0).any()) or bool((distance <= 0).any()):
        raise Fly360Error("launch_toward: speed and distance must be positive")
    centre = target[:, None, :].expand_as(directions)
    start = centre + directions * distance
    aim = centre
    if target_velocity is not None:
        time_to_go = distance / speed  # first-order intercept: where the target will be on arrival
        aim = aim + target_velocity[:, None, :] * time_to_go
    heading = aim - start
    velocity = speed * heading / torch.linalg.norm(heading, dim=-1, keepdim=True).clamp_min(1e-9)
    return start, velocity
