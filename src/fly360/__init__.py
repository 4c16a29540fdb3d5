"""fly360: omnidirectional obstacle avoidance for drones with a 360-degree camera."""

__version__ = "0.1.0"
