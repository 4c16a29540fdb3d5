"""Policy networks: Fly360 SphereConv-GRU and the paper's baselines, with checkpoints and ONNX export."""

from fly360.policies.base import ACTION_DIM, OBS_DIM, InputSpec, Policy, State, encode_depth
from fly360.policies.checkpoint import load, read_config, save
from fly360.policies.export import export_onnx
from fly360.policies.registry import REGISTRY, build, describe, list_policies

__all__ = [
    "ACTION_DIM",
    "OBS_DIM",
    "REGISTRY",
    "InputSpec",
    "Policy",
    "State",
    "build",
    "describe",
    "encode_depth",
    "export_onnx",
    "list_policies",
    "load",
    "read_config",
    "save",
]
