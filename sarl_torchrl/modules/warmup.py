"""The steering baselines' warm-up actions (``train.warmup``): what DSRL / Residual RL do before learning starts.

Why a choice: the SARL paper's tables say "uniformly sampling ``sac.action_range``", but DSRL's
authors warm up with the **base policy's own noise**, N(0, I) (``nakamotoo/dsrl_pi0``: one N(0, 1)
row repeated over the chunk; ``ajwagen/dsrl``: full-chunk N(0, I) clipped to the action box). A
uniform warm-up over [-1, 1]^d fills the replay buffer with a policy that is neither the base nor
near it, and (at d = 7) almost never visits the base's typical noise; which one the baselines get
is one of the hypotheses ``docs/results/steering_diagnostics`` measures.

- ``uniform``: uniform over SAC's box (TorchRL's ``RandomPolicy``; the paper's table).
- ``gaussian``: SAC action ``a = clip(loc + scale * z, -1, 1)``, ``z ~ N(0, I)``. For DSRL, ``loc`` and
  ``scale`` map ``z`` onto the VLA noise ``z`` itself (the base's initial-noise distribution, clipped to
  the box ``sac.action_range * outer_policy.action_magnitude``); for Residual RL, ``z`` in SAC's units
  around zero correction.
- ``base``: the action that leaves the base unchanged (DSRL: noise 0, the temperature-0 base;
  Residual RL: zero correction).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import RandomPolicy
from torchrl.data import TensorSpec

from ..transforms.noise import neutral_action

WARMUPS = ("uniform", "gaussian", "base")


class GaussianAction(TensorDictModuleBase):
    """``action = clip(loc + scale * N(0, I), -1, 1)`` of the spec's shape, from the global generator (as ``RandomPolicy``)."""

    def __init__(self, action_spec: TensorSpec, loc: float, scale: float, action_key="action"):
        super().__init__()
        self.shape, self.loc, self.scale = action_spec.shape, float(loc), float(scale)
        self.in_keys, self.out_keys, self.action_key = [], [action_key], action_key

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        z = torch.randn(self.shape) if self.scale > 0 else torch.zeros(self.shape)
        return td.set(self.action_key, (self.loc + self.scale * z).clamp(-1.0, 1.0))


def noise_gaussian(action_range, magnitude: float) -> tuple[float, float]:
    """(loc, scale) in SAC's [-1, 1] whose image under DSRLNoise's map ``magnitude * scale_to_range(a)`` is N(0, 1)."""
    low, high = (float(x) for x in action_range)
    return -(2.0 * low / (high - low) + 1.0), 2.0 / (float(magnitude) * (high - low))


def warmup_policy(kind: str, method: str, action_spec: TensorSpec, action_range, magnitude: float = 1.0):
    """The module that acts during the first ``train.learning_starts`` episodes of ``method`` (dsrl | residual)."""
    if kind not in WARMUPS:
        raise ValueError(f"train.warmup must be one of {WARMUPS}, got {kind!r}")
    if kind == "uniform":
        return RandomPolicy(action_spec)
    if method == "dsrl":
        loc, scale = noise_gaussian(action_range, magnitude)
    else:
        loc, scale = neutral_action(action_range), 1.0
        if loc is None:
            raise ValueError(f"train.warmup={kind} centres on zero correction, outside sac.action_range={list(action_range)}")
    return GaussianAction(action_spec, loc, scale if kind == "gaussian" else 0.0)
