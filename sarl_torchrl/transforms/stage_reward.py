"""StageProgressReward: a decision-level progress bonus from the task's stage flags.

``env.reward_mode=stage_progress`` in ``sarl train``. A SARL-Bench task reports one flag per
stage (``("stages", name)``, e.g. ``red_cube_on_right_plate``); with Phi(s) = the number of flags
that hold, each decision's reward becomes ``r + scale * (Phi(s') - Phi(s))``: the task's sparse
success reward plus +scale for every stage a decision completes (and -scale for one it undoes).
Over an episode the bonus sums to ``scale * Phi(s_T)`` (it cannot be farmed by toggling a flag),
and it is read at decision ends only, after :class:`~sarl_torchrl.transforms.vla.VLATransform`.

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

    def _potential(self, td: TensorDictBase) -> torch.Tensor:
        flags = [td.get(("stages", k)).float() for k in self.stage_names]
        return torch.stack(flags, 0).sum(0)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        phi = self._potential(tensordict_reset)
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if self._phi is None or mask is None or self._phi.shape != phi.shape:
            self._phi = phi
        else:
            m = mask.reshape(phi.shape)
            self._phi = torch.where(m, phi, self._phi)
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        if self._phi is None:
            raise RuntimeError("StageProgressReward: step before reset")
        phi = self._potential(next_tensordict)
        reward = next_tensordict.get("reward")
        next_tensordict.set("reward", reward + self.scale * (phi - self._phi).reshape(reward.shape).to(reward.dtype))
        self._phi = phi
        return next_tensordict

    def transform_reward_spec(self, reward_spec):
        return reward_spec
