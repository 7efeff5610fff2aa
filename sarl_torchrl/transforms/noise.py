"""DSRLNoise: the outer action is the VLA's initial noise (DSRL, Wagenmaker et al. 2025).

DSRL steers a generative VLA without touching its weights: the RL policy picks the noise the
VLA denoises, the prompt stays fixed to the task instruction. Placed after a
:class:`~sarl_torchrl.transforms.vla.VLATransform` whose prompt list is ``[instruction]``, the
inverse pass maps the SAC action ``a`` in ``[-1, 1]^d`` to ``sac.action_range`` (times
``action_magnitude``), writes it at ``"vla_noise"`` and selects prompt 0; the VLATransform
passes that noise to every VLA query of the decision.

Two noise parameterisations (``mode``):

- ``"repeated"`` (the paper's, after DSRL's pi0 code): one vector of the VLA noise's width
  (its last dimension, 7 for FlowVLA) repeated across the chunk, so ``d = noise_shape[-1]``;
- ``"full"``: the whole noise tensor, ``d = prod(noise_shape)`` (users of the reference code
  report that repeated noise hurts some policies).
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Composite
from torchrl.envs.transforms import Transform

from ..vla.base import NOISE_KEY

MODES = ("repeated", "full")


def scale_to_range(a: torch.Tensor, low: float, high: float) -> torch.Tensor:
    """Affine map of ``a`` in ``[-1, 1]`` onto ``[low, high]`` (SAC always acts in ``[-1, 1]``)."""
    return low + (a.clamp(-1.0, 1.0) + 1.0) * (0.5 * (high - low))


def neutral_action(action_range: Sequence[float]) -> float | None:
    """The SAC action in ``[-1, 1]`` that ``scale_to_range`` maps to 0 (no steering), if 0 is in range."""
    low, high = (float(x) for x in action_range)
    return None if not low <= 0.0 <= high else -(low + high) / (high - low)


def continuous_outer_action_spec(input_spec: Composite, action_key: NestedKey, dim: int, who: str) -> Composite:
    """Swap the fixed-prompt ``Categorical(1)`` a VLATransform exposes for SAC's ``Bounded(-1, 1, dim)``."""
    input_spec = input_spec.clone()
    key = ("full_action_spec", *((action_key,) if isinstance(action_key, str) else action_key))
    old = input_spec[key] if key in input_spec.keys(True) else None
    if getattr(old, "n", None) != 1:
        raise TypeError(f"{who} goes after a VLATransform with one fixed prompt (VLATransform(vla, prompt=instruction))")
    input_spec[key] = Bounded(-1.0, 1.0, shape=(*old.shape, dim), device=old.device)
    return input_spec


class DSRLNoise(Transform):
    """Continuous outer action -> the VLA's initial noise; the prompt index is fixed to 0.

    Args:
        noise_shape: the VLA's ``noise_shape`` (``[chunk, width]``).
        mode: ``"repeated"`` or ``"full"`` (see the module docstring).
        action_range: ``sac.action_range``, where ``[-1, 1]`` lands before the magnitude.
        action_magnitude: scale of the noise box (DSRL's ``action_magnitude``).
    """

    def __init__(
        self,
        noise_shape: Sequence[int],
        mode: str = "repeated",
        action_range: Sequence[float] = (-1.0, 1.0),
        action_magnitude: float = 1.0,
        *,
        action_key: NestedKey = "action",
        noise_key: NestedKey = NOISE_KEY,
    ):
        if noise_shape is None or len(noise_shape) < 1:
            raise ValueError(
                "DSRL needs a VLA with an explicit initial noise (noise_shape is None); use a generative VLA such as FlowVLA"
            )
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        low, high = (float(x) for x in action_range)
        if not high > low:
            raise ValueError(f"sac.action_range must be [low, high] with high > low, got {list(action_range)}")
        if action_magnitude <= 0:
            raise ValueError(f"action_magnitude must be > 0, got {action_magnitude}")
        super().__init__(in_keys=[], out_keys=[], in_keys_inv=[action_key], out_keys_inv=[action_key])
        self.noise_shape = tuple(int(s) for s in noise_shape)
        self.mode, self.low, self.high, self.magnitude = mode, low, high, float(action_magnitude)
        self.action_key, self.noise_key = action_key, noise_key
        self.action_dim = self.noise_shape[-1] if mode == "repeated" else math.prod(self.noise_shape)

    def noise(self, action: torch.Tensor) -> torch.Tensor:
        """``[*B, d]`` action in ``[-1, 1]`` -> ``[*B, *noise_shape]`` noise."""
        if action.shape[-1] != self.action_dim:
            raise ValueError(f"DSRL action has {action.shape[-1]} dims, expected {self.action_dim} ({self.mode} noise)")
        x = self.magnitude * scale_to_range(action.float(), self.low, self.high)
        batch = x.shape[:-1]
        if self.mode == "repeated":
            return x.unsqueeze(-2).expand(*batch, *self.noise_shape).contiguous()
        return x.reshape(*batch, *self.noise_shape)

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(self.action_key)
        tensordict.set(self.noise_key, self.noise(action))
        tensordict.set(self.action_key, torch.zeros(action.shape[:-1], dtype=torch.long, device=action.device))
        return tensordict

    def transform_input_spec(self, input_spec: Composite) -> Composite:
        return continuous_outer_action_spec(input_spec, self.action_key, self.action_dim, type(self).__name__)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(noise_shape={self.noise_shape}, mode={self.mode!r}, dim={self.action_dim})"
