"""SemanticSoftQLoss: discrete soft-Q over prompt-cache slots, masked, with a target ensemble.

The paper's Algorithm 2 (docs/architecture.md, "The semantic soft-Q loss"):

- ``sac.num_qs`` Q-heads with vmapped parameters over one shared encoder (each with a target
  copy, updated by :class:`torchrl.objectives.SoftUpdate` at ``sac.tau``);
- the policy at s' is ``pi(l'|s') = softmax(Q(s', .)/T)`` over the *stored* next candidate mask,
  with Q the online ensemble's mean (the same values the actor samples from);
- ``V(s') = sum_{l' in mask(s')} pi(l'|s') * Qbar(s', l')``, Qbar the target ensemble reduced by
  ``sac.critic_reduction`` (``min`` or ``mean``);
- ``y = r + gamma * (1 - terminated) * V(s')``, ``gamma = 1 - 1/H`` by default (H the task
  horizon in decisions, the semantic MDP's steps; paper Table "MDP definitions"), or ``sac.discount``;
- loss = mean over members and batch of ``(Q_i(s, l) - y)^2``.

The next mask comes from the replay buffer, so a backup never calls the VLM. Bootstrapping is cut
at ``terminated`` only: a horizon cut (``truncated``) still bootstraps from s', as in the paper.
A Q-function that reads the time left (``outer_policy.time_aware``) sets ``set_keys(terminated="done")``:
the cut is then part of its state and ends the backup.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictParams
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule, ValueEstimators

from ..modules.actor import masked_softmax
from ..modules.q_network import FEATURES_KEY

REDUCTIONS = ("min", "mean")


def ensemble_call(module, randomness: str):
    """``(td, params) -> module(td)`` vmapped over a stack of parameters (dim 0), the input shared:
    the ensemble of critics in one call. Public ``torch.vmap`` and ``TensorDict.to_module``: what
    TorchRL's private ``objectives.utils._vmap_func`` does for its own losses."""

    def call(td, params):
        with params.to_module(module, preserve_module_state=False):
            return module(td)

    return torch.vmap(call, (None, 0), randomness=randomness)


class SemanticSoftQLoss(LossModule):
    """Soft-Q loss over a masked discrete prompt space (see the module docstring).

    Args:
        encoder: observation -> ``"q_features"`` (shared by all members; may have no parameters).
        qvalue_network: ``"q_features"`` -> ``"action_value"`` ``[*B, k]`` (copied ``num_qs`` times).
        num_qs: ``sac.num_qs``.
        softmax_temp: ``sac.softmax_temp`` (T).
        gamma: ``sac.discount``.
        critic_reduction: ``sac.critic_reduction``.
    """

    @dataclass
    class _AcceptedKeys:
        """Keys it reads; change them with ``loss.set_keys(name=key)``.

        Attributes:
            action: the chosen slot index. action_value: the network's output. action_mask: the
            candidate mask (read at ``("next", action_mask)``). reward, done, terminated: read at
            ``("next", ...)``. priority: where ``|y - Q|`` (ensemble mean) is written.
        """

        action: NestedKey = "action"
        action_value: NestedKey = "action_value"
        action_mask: NestedKey = "action_mask"
        reward: NestedKey = "reward"
        done: NestedKey = "done"
        terminated: NestedKey = "terminated"
        priority: NestedKey = "td_error"

    tensor_keys: _AcceptedKeys
    encoder: TensorDictModule
    encoder_params: TensorDictParams
    target_encoder_params: TensorDictParams
    qvalue_network: TensorDictModule
    qvalue_network_params: TensorDictParams
    target_qvalue_network_params: TensorDictParams
    default_keys = _AcceptedKeys
    default_value_estimator = ValueEstimators.TD0
    out_keys = ["loss_qvalue", "q_taken", "target_value", "next_value"]

    def __init__(
        self,
        encoder: TensorDictModule,
        qvalue_network: TensorDictModule,
        *,
        num_qs: int = 10,
        softmax_temp: float = 0.03,
        gamma: float = 0.99,
        critic_reduction: str = "min",
    ):
        super().__init__()
        if critic_reduction not in REDUCTIONS:
            raise ValueError(f"critic_reduction must be one of {REDUCTIONS}, got {critic_reduction!r}")
        if num_qs < 1 or softmax_temp <= 0 or not 0 <= gamma <= 1:
            raise ValueError(f"bad num_qs={num_qs}, softmax_temp={softmax_temp} or gamma={gamma}")
        self.encoder_has_params = any(True for _ in encoder.parameters())
        if self.encoder_has_params:
            self.convert_to_functional(encoder, "encoder", create_target_params=True)
        else:
            self.encoder = encoder
        self.convert_to_functional(qvalue_network, "qvalue_network", num_qs, create_target_params=True)
        self.num_qs, self.softmax_temp, self.critic_reduction = int(num_qs), float(softmax_temp), critic_reduction
        self.register_buffer("gamma", torch.tensor(float(gamma)))
        # "different" when a head holds dropout (sac.dropout_rate > 0): each critic draws its own mask
        self._vmap_head = ensemble_call(self.qvalue_network, randomness=self.vmap_randomness)

    def make_value_estimator(self, value_type: ValueEstimators = None, **hyperparams):
        # The target is computed in closed form in forward(); only the discount is a hyperparameter.
        if value_type not in (None, ValueEstimators.TD0):
            raise NotImplementedError(f"{type(self).__name__} computes a one-step (TD0) target only")
        if "gamma" in hyperparams:
            self.gamma.fill_(float(hyperparams["gamma"]))

    # ------------------------------------------------------------------ Q-values
    def _features(self, td: TensorDictBase, target: bool) -> TensorDictBase:
        td = td.select(*self.encoder.in_keys, strict=True).clone(False)
        if not self.encoder_has_params:
            return self.encoder(td)
        params = self.target_encoder_params if target else self.encoder_params
        with params.to_module(self.encoder):
            return self.encoder(td)

    def action_values(self, td: TensorDictBase, target: bool = False) -> torch.Tensor:
        """Q of every member: ``[num_qs, *B, k]``."""
        feats = self._features(td, target).select(FEATURES_KEY)
        prepare = getattr(self.qvalue_network.module, "prepare", None)
        if prepare is not None:  # a head that reads the prompts (PromptEmbeddingHead) embeds them outside the vmap
            prepare()
        params = self.target_qvalue_network_params if target else self.qvalue_network_params
        return self._vmap_head(feats, params).get(self.tensor_keys.action_value)

    @torch.no_grad()
    def policy_values(self, td: TensorDictBase) -> torch.Tensor:
        """The values the policy samples from: the online ensemble's mean ``[*B, k]``.

        Read in eval mode: with ``sac.dropout_rate`` > 0 the dropout regularises the critics'
        training; it does not add noise to the decisions."""
        with self.eval_mode():
            return self.action_values(td).mean(0)

    @contextmanager
    def eval_mode(self):
        """The encoder and heads in eval mode (no dropout) inside the block, as they were after it.

        The functional networks are not registered children: ``self.train()`` does not reach them."""
        nets = [self.qvalue_network, self.encoder]
        was = [m.training for m in nets]
        for m in nets:
            m.train(False)
        try:
            yield
        finally:
            for m, w in zip(nets, was):
                m.train(w)

    def _reduce(self, q: torch.Tensor) -> torch.Tensor:
        return q.min(0).values if self.critic_reduction == "min" else q.mean(0)

    # ------------------------------------------------------------------ the loss
    @torch.no_grad()
    def target(self, td: TensorDictBase, next_online: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``(y, V(s'))``, both ``[*B]``; ``next_online`` = the online ensemble's mean Q(s', .) if known."""
        k = self.tensor_keys
        nxt = td.get("next")
        mask = nxt.get(k.action_mask).bool()
        terminated = nxt.get(k.terminated).reshape(mask.shape[:-1]).bool()
        # A terminal state's mask does not matter (its value is cut); keep softmax defined there.
        mask = torch.where(terminated.unsqueeze(-1) & ~mask.any(-1, keepdim=True), torch.ones_like(mask), mask)
        if next_online is None:
            next_online = self.action_values(nxt).mean(0)
        pi = masked_softmax(next_online, mask, self.softmax_temp)
        qbar = self._reduce(self.action_values(nxt, target=True))
        v = torch.where(mask, pi * qbar, torch.zeros_like(qbar)).sum(-1)
        r = nxt.get(k.reward).reshape(v.shape)
        y = r + self.gamma * (~terminated).to(v.dtype) * v
        return y, v

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        k = self.tensor_keys
        keys = self.encoder.in_keys
        if self.encoder_has_params:
            # A learned encoder (pixels): s' only feeds the target's policy, so it goes through the online
            # network without a graph; a backward through the conv trunk over s' would be wasted work.
            q = self.action_values(tensordict.select(*keys))  # [E, B, k]
            with torch.no_grad():
                next_online = self.action_values(tensordict.get("next").select(*keys)).mean(0)
        else:
            # One online pass over s and s' together: a parameter-free encoder's rows are cheap, and one
            # batched head call is faster than two.
            b = tensordict.shape[0]
            both = torch.cat([tensordict.select(*keys), tensordict.get("next").select(*keys)], 0)
            q_both = self.action_values(both)  # [E, 2B, k]
            q, next_online = q_both[:, :b], q_both[:, b:].detach().mean(0)
        y, v = self.target(tensordict, next_online=next_online)
        a = tensordict.get(k.action).long().reshape(q.shape[1:-1])
        q_taken = q.gather(-1, a.unsqueeze(0).unsqueeze(-1).expand(q.shape[0], *a.shape, 1)).squeeze(-1)  # [E, *B]
        loss = (q_taken - y.unsqueeze(0)).pow(2).mean()
        tensordict.set(k.priority, (q_taken.mean(0) - y).abs().detach())
        return TensorDict(
            {"loss_qvalue": loss, "q_taken": q_taken.detach().mean(), "target_value": y.mean(), "next_value": v.mean()},
            batch_size=[],
        )
