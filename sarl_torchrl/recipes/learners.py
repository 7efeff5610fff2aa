"""The learners' gradient steps, apart from the scripts that own them (so ``benchmarks/learner.py`` times the real thing).

:class:`SACLearner` (DSRL / Residual RL): TorchRL's ``SACLoss``, one Adam with a param group per
loss part (``sac.actor_lr`` / ``critic_lr`` / ``temp_lr``), ``SoftUpdate`` at ``sac.tau``.
:class:`SoftQLearner` (SARL): :class:`~sarl_torchrl.objectives.SemanticSoftQLoss`, one Adam at
``sac.critic_lr``, ``SoftUpdate``. ``learn(batch)`` is one step and returns the loss tensordict.
For speed, without changing a step beyond float32 rounding (``tests/test_learners.py``): the Adams
run ``fused=True`` (the CPU default loops over tensors: 1.5 ms of a 38 ms DSRL step), and
:class:`ForeachSoftUpdate` lists the parameter pairs once, one ``torch._foreach_lerp_`` per network.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import TensorSpec
from torchrl.objectives import SoftUpdate

from ..objectives import EnsembleSACLoss, SemanticSoftQLoss


class ForeachSoftUpdate(SoftUpdate):
    """TorchRL's ``SoftUpdate``, its source/target leaves listed once at construction.

    ``step()`` is ``target.lerp_(source, 1 - eps)`` for every pair, exactly as ``SoftUpdate.step``
    (which goes through ``TensorDict.lerp_`` -> ``torch._foreach_lerp_``), without re-walking the
    tensordicts each step. The lists hold the loss module's own tensors, so ``load_state_dict``
    (an in-place copy) keeps them valid; build a new updater after replacing them (e.g. ``.to()``).
    """

    def __init__(self, loss_module, *, eps: float | None = None, tau: float | None = None):
        super().__init__(loss_module, eps=eps, tau=tau)
        names = list(self._sources.keys())
        self._pairs = [
            (self._targets.get(f"target_{n}")._values_list(True, True), self._sources.get(n)._values_list(True, True))
            for n in names
        ]

    @torch.no_grad()
    def step(self) -> None:
        for targets, sources in self._pairs:
            torch._foreach_lerp_(targets, sources, 1 - self.eps)


class SACLearner:
    """TorchRL's ``SACLoss`` + Adam + ``SoftUpdate`` (see the module docstring).

    ``critic_reduction`` / ``backup_entropy``: :class:`~sarl_torchrl.objectives.EnsembleSACLoss`'s
    (``"min"`` / ``True`` is the stock loss's arithmetic). ``fast=False``: the plain set-up
    (per-tensor Adam, stock ``SoftUpdate``), for comparisons."""

    def __init__(
        self,
        actor,
        qvalue,
        *,
        action_spec: TensorSpec,
        num_qs: int,
        gamma: float,
        tau: float,
        alpha_init: float,
        target_entropy: float,
        actor_lr: float,
        critic_lr: float,
        temp_lr: float,
        critic_reduction: str = "min",
        backup_entropy: bool = True,
        fast: bool = True,
    ):
        self.loss = EnsembleSACLoss(
            actor,
            qvalue,
            num_qvalue_nets=int(num_qs),
            loss_function="l2",
            alpha_init=float(alpha_init),
            target_entropy=float(target_entropy),
            action_spec=action_spec,
            critic_reduction=str(critic_reduction),
            backup_entropy=bool(backup_entropy),
        )
        self.loss.make_value_estimator(gamma=float(gamma))
        self.updater = (ForeachSoftUpdate if fast else SoftUpdate)(self.loss, tau=float(tau))
        # One Adam, one param group per loss part (each at its own learning rate): Adam is per-parameter,
        # so this is three Adams' arithmetic in one optimizer call (the hand-written step's layout).
        groups = [
            {"params": list(self.loss.actor_network_params.flatten_keys().values()), "lr": float(actor_lr)},
            {"params": list(self.loss.qvalue_network_params.flatten_keys().values()), "lr": float(critic_lr)},
            {"params": [self.loss.log_alpha], "lr": float(temp_lr)},
        ]
        self.optim = torch.optim.Adam(groups, **({"fused": True} if fast else {}))

    def learn(self, batch: TensorDictBase) -> TensorDictBase:
        out = self.loss(batch)
        self.optim.zero_grad(set_to_none=True)
        (out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]).backward()
        self.optim.step()
        self.updater.step()
        return out

    def state_dict(self) -> dict:
        return {"loss": self.loss.state_dict(), "optim": self.optim.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.loss.load_state_dict(state["loss"])
        self.optim.load_state_dict(state["optim"])


class SoftQLearner:
    """SARL's ``SemanticSoftQLoss`` + one Adam + ``SoftUpdate`` (see the module docstring; ``fast`` as for :class:`SACLearner`).

    ``loss_cls`` / ``loss_kwargs``: a subclass of the loss and its extra arguments (an offline variant's)."""

    def __init__(
        self,
        encoder,
        head,
        *,
        num_qs: int,
        softmax_temp: float,
        gamma: float,
        critic_reduction: str,
        tau: float,
        lr: float,
        fast: bool = True,
        loss_cls: type = SemanticSoftQLoss,
        loss_kwargs: dict | None = None,
    ):
        self.loss = loss_cls(
            encoder,
            head,
            num_qs=int(num_qs),
            softmax_temp=float(softmax_temp),
            gamma=float(gamma),
            critic_reduction=str(critic_reduction),
            **(loss_kwargs or {}),
        )
        self.updater = (ForeachSoftUpdate if fast else SoftUpdate)(self.loss, tau=float(tau))
        self.optim = torch.optim.Adam(self.loss.parameters(), lr=float(lr), **({"fused": True} if fast else {}))

    def learn(self, batch: TensorDictBase) -> TensorDictBase:
        out = self.loss(batch)
        self.optim.zero_grad(set_to_none=True)
        out["loss_qvalue"].backward()
        self.optim.step()
        self.updater.step()
        return out

    def state_dict(self) -> dict:
        return {"loss": self.loss.state_dict(), "optim": self.optim.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.loss.load_state_dict(state["loss"])
        self.optim.load_state_dict(state["optim"])
