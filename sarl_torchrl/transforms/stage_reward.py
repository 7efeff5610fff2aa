"""StageProgressReward: a decision-level progress bonus from the task's stage flags.

``env.reward_mode=stage_progress`` in ``sarl train``. A SARL-Bench task reports one flag per
stage, in task order (``("stages", name)``, e.g. ``hammer_on_plate``, ``ball_grasped``). A stage
*counts* when its flag holds and every earlier stage has been reached in this episode (reached =
counted once; "grasped" stages are transient by design). With Phi(s) = the number of stages that
count, each decision's reward becomes ``r + scale * (Phi(s') - Phi(s))``: the task's sparse
success reward plus +scale for a stage completed in order (and -scale for one undone). Order
matters: grasping the ball before the hammer is on the plate earns nothing, so the bonus does
not lure the policy into a dead end. Over an episode it sums to ``scale * Phi(s_T)`` (flags
cannot be farmed by toggling). It is read at decision ends only, after
:class:`~sarl_torchrl.transforms.vla.VLATransform`.

This is reward shaping with privileged task knowledge (the stage flags), a departure from the
paper's sparse success reward; runs record which reward they used.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.envs.transforms import Transform


class StageProgressReward(Transform):
    def __init__(self, stage_names: tuple[str, ...], scale: float = 1.0):
        if not stage_names:
            raise ValueError("StageProgressReward needs a task with stage flags")
        super().__init__(in_keys=[("stages", k) for k in stage_names], out_keys=["reward"])
        self.stage_names, self.scale = tuple(stage_names), float(scale)
        self._phi: torch.Tensor | None = None
        self._reached: torch.Tensor | None = None

    def _potential(self, td: TensorDictBase, reached: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(Phi, updated reached) for flags ``[*B, 1]`` per stage; ``reached`` is ``[S, *B, 1]``."""
        flags = torch.stack([td.get(("stages", k)).bool() for k in self.stage_names], 0)
        counts = torch.zeros_like(flags)
        reached = reached.clone()
        earlier = torch.ones_like(flags[0])
        for k in range(flags.shape[0]):
            counts[k] = flags[k] & earlier
            reached[k] |= counts[k]
            earlier = earlier & reached[k]
        return counts.float().sum(0), reached

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        fresh = torch.zeros(
            (len(self.stage_names), *tensordict_reset.get(("stages", self.stage_names[0])).shape), dtype=torch.bool
        )
        phi, reached = self._potential(tensordict_reset, fresh)
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if self._phi is None or mask is None or self._phi.shape != phi.shape:
            self._phi, self._reached = phi, reached
        else:
            m = mask.reshape(phi.shape)
            self._phi = torch.where(m, phi, self._phi)
            self._reached = torch.where(m.unsqueeze(0), reached, self._reached)
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        if self._phi is None:
            raise RuntimeError("StageProgressReward: step before reset")
        phi, self._reached = self._potential(next_tensordict, self._reached)
        reward = next_tensordict.get("reward")
        next_tensordict.set("reward", reward + self.scale * (phi - self._phi).reshape(reward.shape).to(reward.dtype))
        self._phi = phi
        return next_tensordict
