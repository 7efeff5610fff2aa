"""OraclePrompt: writes the prompt the task's prompt-oracle sequence would send at the next decision.

The prompt oracle (``envs/oracle.py``) reads the episode's referents from the simulator (which
cube is leftmost at reset...), so it must run where the simulator is: in the env worker. This
transform builds the oracle at each reset and writes, at reset and after every decision, the
prompt it sends at the decision about to be taken at ``"oracle_prompt"`` (``NonTensor``): an
open-loop sequence's next prompt (the last repeats), or a closed-loop oracle's first step not yet
done in the current state (:class:`~sarl_torchrl.envs.oracle.PromptStep`). The learner's process then reads it from the tensordict:
``method=prompt_oracle`` sends it, SARL's candidate diagnostic checks whether the VLM offered it.
"""

from __future__ import annotations

from typing import Callable

from tensordict import TensorDictBase
from torchrl.data import Composite, NonTensor
from torchrl.envs.transforms import Transform

from ..envs.oracle import next_prompt
from .vla import base_env_of

ORACLE_PROMPT_KEY = "oracle_prompt"


class OraclePrompt(Transform):
    """See the module docstring. ``sequence_of(unwrapped_env) -> list[str | PromptStep]`` is the task's oracle."""

    def __init__(self, sequence_of: Callable[[object], list[str]], out_key: str = ORACLE_PROMPT_KEY):
        super().__init__(in_keys=[], out_keys=[out_key])
        self.sequence_of, self.out_key = sequence_of, out_key
        self._sequence: list[str] = []
        self._t = 0

    def _write(self, td: TensorDictBase) -> TensorDictBase:
        td.set_non_tensor(self.out_key, next_prompt(self._sequence, base_env_of(self).unwrapped, self._t))
        return td

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        if tensordict_reset.batch_size.numel() != 1:
            raise ValueError("OraclePrompt runs in a one-env worker (the oracles read one episode's referents)")
        self._sequence = list(self.sequence_of(base_env_of(self).unwrapped))
        if not self._sequence:
            raise ValueError("the prompt oracle returned an empty sequence")
        self._t = 0
        return self._write(tensordict_reset)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        self._t += 1
        return self._write(next_tensordict)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec[self.out_key] = NonTensor(
            shape=observation_spec.shape, example_data="pick up the red cube", device=observation_spec.device
        )
        return observation_spec
