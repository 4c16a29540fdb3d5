"""``fly360-joint``: the paper's joint depth-policy ablation, RGB panorama in, trained end to end.

The network is the panodepth depth network followed by the Fly360 policy:
``rgb (B, 3, H, W) -> PanoDepthNet -> metric depth -> encode_depth -> ConvGRUPolicy``. Both parts are trained
together by the ordinary policy trainer from the simulator's loss (``fly360 train --method fly360-joint``),
so the depth stage is shaped by the control objective rather than by depth supervision; it may start from
a trained panodepth checkpoint (``depth_init``). In training the depth network's activations are
recomputed in the backward pass (``recompute``): stored for every step of a rollout they would take
gigabytes, recomputing costs one more depth forward per step.

The controller renders RGB for this policy (its :class:`~fly360.policies.base.InputSpec` says
``modality="rgb"``), and the encoded-depth training noise does not apply (there is no rendered depth to
perturb: the depth network's own errors take its place).
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor
from torch.utils.checkpoint import checkpoint

from fly360.errors import Fly360Error
from fly360.perception.panodepth import DEFAULT_WEIGHTS, PanoDepthConfig, PanoDepthNet, load_network
from fly360.policies.base import InputSpec, Policy, State, encode_depth
from fly360.policies.convgru import ConvGRUPolicy


class JointPolicy(Policy):
    """``forward(rgb (B, 3, H, W), obs, state)``: depth network, depth encoding, then the Fly360 policy."""

    state_names = ("h",)

    def __init__(self, depth_net: PanoDepthNet, policy: ConvGRUPolicy, recompute: bool = True) -> None:
        super().__init__()
        c = depth_net.config
        if (policy.spec.height, policy.spec.width, policy.spec.channels) != (c.height, c.width, 1):
            raise Fly360Error(
                f"fly360-joint: the depth network ({c.height}x{c.width}) and the policy input "
                f"{policy.spec.depth_shape} must be the same ERP size"
            )
        self.spec = InputSpec("erp", c.height, c.width, 3, modality="rgb")
        self.depth_net, self.policy, self.recompute = depth_net, policy, recompute

    def state_shapes(self) -> tuple[tuple[int, ...], ...]:
        return self.policy.state_shapes()

    def depth(self, rgb: Tensor) -> Tensor:
        """The depth stage alone: metric radial distance ``(B, H, W)``."""
        if self.recompute and self.training and torch.is_grad_enabled():
            return checkpoint(self.depth_net, rgb, use_reentrant=False)
        return self.depth_net(rgb)

    def step(self, rgb: Tensor, obs: Tensor, state: State) -> tuple[Tensor, State]:
        return self.policy.step(encode_depth(self.depth(rgb)[:, None]), obs, state)


def init_depth_from(net: PanoDepthNet, path: str) -> None:
    """Copy a trained panodepth checkpoint's weights into ``net`` (``"shipped"``: ``weights/panodepth``)."""
    source = DEFAULT_WEIGHTS if path == "shipped" else Path(path)
    trained = load_network(source)
    mine, theirs = net.config.to_dict(), trained.config.to_dict()
    mine.pop("init_depth")
    theirs.pop("init_depth")
    if mine != theirs:
        raise Fly360Error(
            f"fly360-joint: depth_init {source} holds a panodepth network {theirs}, this policy needs {mine}: "
            "pick matching height/width/depth_channels or train a matching one with `fly360 train-depth`"
        )
    net.load_state_dict(trained.state_dict())


def build_joint(
    height: int, width: int, padding: str, hidden: int, pool: int, depth_channels: tuple[int, ...] | list[int],
    depth_init: str, recompute: int, layers: list,
) -> JointPolicy:  # fmt: skip
    """The registry factory's body (``fly360.policies.registry.fly360_joint`` documents the options)."""
    depth_net = PanoDepthNet(PanoDepthConfig(height=height, width=width, channels=tuple(depth_channels)))
    if depth_init:
        init_depth_from(depth_net, depth_init)
    policy = ConvGRUPolicy(InputSpec("erp", height, width, 1), layers, hidden, padding, pool)
    return JointPolicy(depth_net, policy, bool(recompute))
