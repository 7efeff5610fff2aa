"""EnsembleSACLoss: TorchRL's stock ``SACLoss`` with the two critic choices DSRL's authors make differently.

Why a subclass: the stock loss reduces its critic ensemble by ``min`` in both the backup and the
actor loss, and backs up the entropy term (``Q - alpha log pi``). DSRL's pi0 code
(``nakamotoo/dsrl_pi0``, the code the SARL paper's DSRL and Residual RL tables modify) uses the
**mean** over its 10 critics in both places and **no entropy term in the backup** (the
temperature still shapes the actor and is still tuned to the target entropy). On our PlaceCube runs
the backed-up entropy bonus measured ~11 of a Q of 13.4 (docs/results/steering_diagnostics), so
this choice is one of the hypotheses the steering diagnostics measure
(``sac.critic_reduction``, ``sac.backup_entropy``).

With ``critic_reduction="min"`` and ``backup_entropy=True`` every call goes to the stock code, so a
run with those settings is the stock ``SACLoss``'s, number for number (``tests/test_golden_runs.py``).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torch import Tensor
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import SACLoss
from torchrl.objectives.sac import compute_rsample_log_prob

REDUCTIONS = ("min", "mean")


class EnsembleSACLoss(SACLoss):
    """``SACLoss`` (v2, no value network) with ``critic_reduction`` in {"min", "mean"} and ``backup_entropy``.

    ``critic_reduction`` reduces the critic ensemble in the TD target and in the actor loss (DSRL's
    ``critic_reduction``); ``backup_entropy=False`` drops ``-alpha log pi(a'|s')`` from the TD
    target (DSRL's ``backup_entropy``). Other arguments are ``SACLoss``'s.
    """

    def __init__(self, *args, critic_reduction: str = "min", backup_entropy: bool = True, **kwargs):
        if critic_reduction not in REDUCTIONS:
            raise ValueError(f"critic_reduction must be one of {REDUCTIONS}, got {critic_reduction!r}")
        super().__init__(*args, **kwargs)
        if self._version != 2:
            raise ValueError("EnsembleSACLoss is SAC v2 (no value network): pass value_network=None")
        self.critic_reduction, self.backup_entropy = critic_reduction, bool(backup_entropy)

    @property
    def stock(self) -> bool:
        return self.critic_reduction == "min" and self.backup_entropy

    def _reduce(self, q: Tensor) -> Tensor:
        return q.min(0)[0] if self.critic_reduction == "min" else q.mean(0)

    def _compute_target_v2(self, tensordict: TensorDictBase) -> Tensor:
        return super()._compute_target_v2(tensordict) if self.stock else self._target(tensordict)

    def _target(self, tensordict: TensorDictBase) -> Tensor:
        """The TD target under ``critic_reduction`` and ``backup_entropy`` (at min / True: the stock one's numbers)."""
        if self.skip_done_states:
            raise NotImplementedError("EnsembleSACLoss with a non-stock backup does not skip done states")
        tensordict = tensordict.clone(False)
        with torch.no_grad():
            next_td = tensordict.get("next").copy()
            with (
                set_exploration_type(ExplorationType.RANDOM),
                self.actor_network_params.to_module(self.actor_network, preserve_module_state=False),
            ):
                next_action, next_log_prob = compute_rsample_log_prob(self.actor_network.get_dist(next_td))
            next_td.set(self.tensor_keys.action, next_action)
            q = self._vmap_qnetworkN0(next_td, self.target_qvalue_network_params).get(self.tensor_keys.state_action_value)
            value = self._reduce(q)  # [B, 1]
            if self.backup_entropy:
                value = value - self._alpha * next_log_prob.reshape(value.shape)
            tensordict.set(("next", self.value_estimator.tensor_keys.value), value)
            return self.value_estimator.value_estimate(tensordict).squeeze(-1)

    def actor_loss(self, tensordict: TensorDictBase) -> tuple[Tensor, dict[str, Tensor]]:
        if self.critic_reduction == "min":
            return super().actor_loss(tensordict)
        weights = self._maybe_get_priority_weight(tensordict)
        with (
            set_exploration_type(ExplorationType.RANDOM),
            self.actor_network_params.to_module(self.actor_network, preserve_module_state=False),
        ):
            a, log_prob = compute_rsample_log_prob(self.actor_network.get_dist(tensordict))
        td_q = tensordict.select(*self.qvalue_network.in_keys, strict=False)
        td_q.set(self.tensor_keys.action, a)
        q = self._vmap_qnetworkN0(td_q, self._cached_detached_qvalue_params).get(self.tensor_keys.state_action_value)
        q = q.mean(0).squeeze(-1)
        loss = self._reduce_loss(self._alpha * log_prob - q, tensordict=tensordict, weights=weights)
        return loss, {"log_prob": log_prob.detach()}
