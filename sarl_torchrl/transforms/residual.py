"""ResidualAction: the outer action is a small correction added to the VLA's actions (Residual RL).

Residual RL keeps the VLA under the fixed task prompt and learns a correction around it. The
policy must see what it corrects, so at every reset and decision end this transform queries the
VLA with the instruction on the new observation and puts the proposal, ``T = high_level_step``
base actions, in the observation at ``("vla_action", "chunk")`` (TorchRL's VLA key). The inverse
pass maps the SAC action ``a`` in ``[-1, 1]^(T * A)`` to ``sac.action_range`` (sim: +-0.1), adds
it to that proposal and hands the sum to the :class:`~sarl_torchrl.transforms.vla.VLATransform`
before it as its planned chunk (clamped to the env's action box there). The paper's sim setting:
``T = policy_chunk_size = 10`` and ``A = 7``, so the action has 70 dimensions and the policy's
input holds the 70 proposed values besides proprio.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform

from ..envs.maniskill import OBJECTS_KEY
from ..vla.base import CHUNK_KEY, VLA
from .noise import continuous_outer_action_spec, scale_to_range
from .vla import PLANNED_CHUNK_KEY, STATE_KEY, base_env_of, vla_inputs


class ResidualAction(Transform):
    """Continuous outer action -> VLA proposal + scaled correction, ``high_level_step`` base steps.

    Args:
        vla: the VLA (the same object the VLATransform holds).
        instruction: the fixed task prompt.
        high_level_step: base steps per decision (at most the VLA's ``chunk_size``: one proposal
            covers the whole decision).
        action_range: ``sac.action_range`` of the correction.
    """

    def __init__(
        self,
        vla: VLA,
        instruction: str,
        high_level_step: int,
        action_range=(-0.1, 0.1),
        *,
        action_key: NestedKey = "action",
        proposal_key: NestedKey = CHUNK_KEY,
        planned_chunk_key: NestedKey = PLANNED_CHUNK_KEY,
        objects_key: NestedKey = OBJECTS_KEY,
    ):
        if not 1 <= int(high_level_step) <= vla.chunk_size:
            raise ValueError(
                f"Residual RL's high_level_step must be in [1, {vla.chunk_size}] (the VLA's chunk), got {high_level_step}"
            )
        low, high = (float(x) for x in action_range)
        if not high > low:
            raise ValueError(f"sac.action_range must be [low, high] with high > low, got {list(action_range)}")
        super().__init__(in_keys=[], out_keys=[proposal_key], in_keys_inv=[action_key], out_keys_inv=[action_key])
        self.vla, self.instruction, self.steps = vla, str(instruction), int(high_level_step)
        self.objects_key = objects_key  # the VLA's object rows: the simulator's or the perceived ones
        self.low, self.high = low, high
        self.action_key, self.proposal_key, self.planned_chunk_key = action_key, proposal_key, planned_chunk_key
        self.base_action_dim = int(vla.action_dim)
        self.action_dim = self.steps * self.base_action_dim

    def correction(self, action: torch.Tensor) -> torch.Tensor:
        """``[*B, T * A]`` in ``[-1, 1]`` -> ``[*B, T, A]`` in ``sac.action_range``."""
        if action.shape[-1] != self.action_dim:
            raise ValueError(f"residual action has {action.shape[-1]} dims, expected {self.action_dim}")
        return scale_to_range(action.float(), self.low, self.high).reshape(*action.shape[:-1], self.steps, self.base_action_dim)

    def _propose(self, td: TensorDictBase) -> TensorDictBase:
        state, objects = td.get(STATE_KEY), td.get(self.objects_key, None)
        batch = state.shape[:-1]
        b = int(batch.numel())
        objects = None if objects is None or not self.vla.needs_objects else objects.reshape(b, *objects.shape[-2:])
        with torch.no_grad():
            chunk = self.vla.act(
                state.reshape(b, -1), objects, [self.instruction] * b, **vla_inputs(self.vla, lambda: base_env_of(self), b)
            )
        td.set(self.proposal_key, chunk[:, : self.steps].reshape(*batch, self.steps, chunk.shape[-1]))
        return td

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(self.action_key)
        proposal = tensordict.get(self.proposal_key, None)
        if proposal is None:
            raise KeyError(f"ResidualAction needs the VLA proposal at {self.proposal_key} (reset the env first)")
        tensordict.set(self.planned_chunk_key, proposal + self.correction(action))
        tensordict.set(self.action_key, torch.zeros(action.shape[:-1], dtype=torch.long, device=action.device))
        return tensordict

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._propose(next_tensordict)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._propose(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        shape = observation_spec.shape
        observation_spec[self.proposal_key] = Unbounded(
            (*shape, self.steps, self.base_action_dim), device=observation_spec.device
        )
        return observation_spec

    def transform_input_spec(self, input_spec: Composite) -> Composite:
        return continuous_outer_action_spec(input_spec, self.action_key, self.action_dim, type(self).__name__)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(steps={self.steps}, dim={self.action_dim}, range=[{self.low}, {self.high}])"
