"""BoltzmannActor: l ~ softmax(Q(s, .) / T) over the candidate mask (paper Algorithm 2).

Under TorchRL's deterministic exploration type (``set_exploration_type(ExplorationType.DETERMINISTIC)``
or ``MODE``) it acts greedily over the mask instead; with ``uniform=True`` it samples uniformly
among the candidates (the ``train.learning_starts`` episodes).

Why not TorchRL's ``ProbabilisticActor`` over a ``MaskedCategorical``: both draw from the global
generator, and measured here they drew the same slots, but ``MaskedCategorical``'s probabilities
differ from this softmax by up to 8e-10, and a multinomial draw over other last bits may pick
another slot: every shipped number would then be in question (issue 60's rule: a TorchRL part that
could move a random stream is adopted only with a full-run proof). ``action_probs`` is also what
the decision audit reads.
"""

from __future__ import annotations

from typing import Callable

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.envs.utils import ExplorationType, exploration_type


def masked_softmax(q: torch.Tensor, mask: torch.Tensor, temperature: float) -> torch.Tensor:
    """softmax(q / T) restricted to ``mask`` (probability exactly 0 outside it)."""
    if temperature <= 0:
        raise ValueError(f"softmax temperature must be > 0, got {temperature}")
    if not bool(mask.any(-1).all()):
        raise ValueError("a state has an empty candidate mask")
    logits = torch.where(mask, q / temperature, torch.full_like(q, -torch.inf))
    return torch.softmax(logits, -1)


class BoltzmannActor(TensorDictModuleBase):
    """Reads the candidate mask, writes ``"action"`` (slot index), ``"action_probs"`` and (but uniformly)
    ``"action_values"``, the Q-values the probabilities come from.

    Args:
        action_values: ``td -> Q [*B, k]`` (e.g. ``SemanticSoftQLoss.policy_values``, the online
            ensemble's mean).
        temperature: ``sac.softmax_temp``.
    """

    def __init__(
        self,
        action_values: Callable[[TensorDictBase], torch.Tensor],
        temperature: float,
        *,
        mask_key: NestedKey = "action_mask",
        action_key: NestedKey = "action",
        uniform: bool = False,
        generator: torch.Generator | None = None,
    ):
        super().__init__()
        self.action_values, self.temperature, self.uniform = action_values, float(temperature), bool(uniform)
        self.mask_key, self.action_key = mask_key, action_key
        self.generator = generator
        self.in_keys, self.out_keys = [mask_key], [action_key, "action_probs"]

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        mask = tensordict.get(self.mask_key).bool()
        if self.uniform:
            probs = mask.float() / mask.float().sum(-1, keepdim=True)
        else:
            q = self.action_values(tensordict)
            probs = masked_softmax(q, mask, self.temperature)
            tensordict.set("action_values", q)  # what a person watching the run sees (sarl console run=DIR)
        if exploration_type() in (ExplorationType.DETERMINISTIC, ExplorationType.MODE) and not self.uniform:
            action = torch.where(mask, probs, torch.full_like(probs, -1.0)).argmax(-1)
        else:
            flat = probs.reshape(-1, probs.shape[-1])
            action = torch.multinomial(flat, 1, generator=self.generator).reshape(probs.shape[:-1])
        tensordict.set(self.action_key, action)
        tensordict.set("action_probs", probs)
        return tensordict
