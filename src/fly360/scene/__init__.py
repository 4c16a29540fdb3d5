"""Scenes: primitives, the padded batch, scene files and procedural worlds."""

from fly360.scene.primitives import Box, Cylinder, Plane, Scene, SceneBatch, Sphere

__all__ = ["Box", "Cylinder", "Plane", "Scene", "SceneBatch", "Sphere"]
