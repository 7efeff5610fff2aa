"""SemanticActionSpace: the prompt cache, each decision's candidate set and its action mask.

The paper's in-practice prompt space (Appendix "In-practice Optimizations", Algorithm 2): a cache
C of at most ``cache_size`` (k) prompts; the semantic action is an index into C, so the action
spec is ``Categorical(k)`` and each decision's candidate set is a boolean ``action_mask`` over
those k slots. While C has free slots, a refresh asks the VLM *open-endedly* and its new prompts
join C; once C is full, the VLM may only *select* from C. At most ``max_candidates`` prompts are
offered per decision, refreshed at decisions 1, 1 + t_vlm, 1 + 2 t_vlm, ... of each episode and
reused in between (``GetCandidates``).

The cache lives here, once: the inverse pass writes the chosen slot's prompt *text* at
``"vla_prompt"`` beside the slot index, and :class:`~sarl_torchrl.transforms.vla.VLATransform`
(before this transform in the stack) reads the text. So env workers (a ``ParallelEnv`` of
``ManiSkillEnv -> VLATransform`` under this transform) never hold a cache of their own. This
transform sits after the VLA transform, so the VLM sees the observation (and image) at each
decision end and its candidates are in the *next* observation: the replay buffer then holds the
next state's mask and TD backups never call the VLM. With several envs, their VLM requests at a
decision go out together (:meth:`~sarl_torchrl.vlm.base.VLM.propose_batch` /
:meth:`~sarl_torchrl.vlm.base.VLM.select_batch`: one batched call, or concurrent requests). Put TorchRL's :class:`~torchrl.envs.transforms.ActionMask`
after it to keep the action spec's mask in step (``env.rand_action()`` then samples candidates).

Faults never end a run: a request that faults (:class:`~sarl_torchrl.vlm.base.VLMFault`: a
timeout, an HTTP error after retries, a reply that fails validation) leaves that env with its
previous candidate set, or, at an episode's first decision, the instruction (or, with the cache
full and the instruction not in it, the first cached prompts); :attr:`faults` counts faults by
kind and :attr:`fallbacks` the fallbacks used.

Reports its VLM's call count (:attr:`num_vlm_calls`), writes the candidate prompts (joined by " | ") at
``candidates_key`` for logs, rejects a chosen action outside the mask, and saves/restores the
cache, the refresh clocks and the VLM's randomness with the module's ``state_dict``.
"""

from __future__ import annotations

import copy
from contextlib import contextmanager
from typing import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Binary, Categorical, Composite, NonTensor
from torchrl.data.vla.schema import IMAGE_KEY, STATE_KEY  # TorchRL's VLA vocabulary, one place
from torchrl.envs.transforms import Transform

from ..data.prompt_cache import PromptCache
from ..envs.maniskill import OBJECTS_KEY
from ..episodes import DIAGNOSTICS_KEY
from ..vla.base import prompts_from, set_strings
from ..vlm.base import VLM, Scene, VLMFault
from .oracle_prompt import ORACLE_PROMPT_KEY
from .vla import VLA_PROMPT_KEY, VLM_IMAGE_KEY

CANDIDATE_SEPARATOR = " | "
#: Is the prompt oracle's next prompt among the candidates? Written where an OraclePrompt
#: transform (in the worker) gives ``"oracle_prompt"``: SARL's candidate diagnostic.
ORACLE_IN_CANDIDATES = "oracle_in_candidates"


class SemanticActionSpace(Transform):
    """Prompt cache + per-decision candidate mask (see the module docstring).

    Args:
        vlm: the candidate proposer.
        cache: the prompt cache C (:class:`~sarl_torchrl.data.prompt_cache.PromptCache`, or its k
            slot strings), which this transform fills.
        instruction: the task instruction the VLM is given.
        max_candidates: ``outer_policy.max_candidates``.
        t_vlm: refresh period in decisions (``t_vlm``; 1 = refresh every decision).
        vlm_free: VLM-free deployment (``eval.vlm_free``): the candidate set is every cached
            prompt, and the VLM is never asked.
        mask_key, action_key, candidates_key: output / checked keys.
        prompt_key: where the chosen prompt's text is written for the VLA transform.
        objects_key: the object rows of the scene the VLM is given (the perceived ones in a camera-only run).
    """

    def __init__(
        self,
        vlm: VLM,
        cache: PromptCache | Sequence[str],
        instruction: str,
        *,
        max_candidates: int,
        t_vlm: int = 1,
        vlm_free: bool = False,
        mask_key: NestedKey = "action_mask",
        action_key: NestedKey = "action",
        candidates_key: NestedKey = "candidates",
        prompt_key: NestedKey = VLA_PROMPT_KEY,
        objects_key: NestedKey = OBJECTS_KEY,
    ):
        cache = cache if isinstance(cache, PromptCache) else PromptCache(cache)
        if max_candidates < 1 or t_vlm < 1:
            raise ValueError(f"max_candidates and t_vlm must be >= 1, got {max_candidates}, {t_vlm}")
        super().__init__(
            in_keys=[], out_keys=[mask_key, candidates_key], in_keys_inv=[action_key], out_keys_inv=[action_key, prompt_key]
        )
        self.prompt_key, self.objects_key = prompt_key, objects_key
        self.vlm, self.cache, self.instruction = vlm, cache, instruction
        self.max_candidates, self.t_vlm = int(max_candidates), int(t_vlm)
        self.vlm_free = bool(vlm_free)
        self.mask_key, self.action_key, self.candidates_key = mask_key, action_key, candidates_key
        self._t: list[int] = []  # per env: 1-based index of the decision about to be taken
        self._prev: list[list[int]] = []  # per env: the current candidate slots
        self._operator = False
        self.state_before_reset: dict | None = None
        self.faults: dict[str, int] = {}  # VLM faults by kind
        self.fallbacks: dict[str, int] = {}  # what the faulted decisions used instead

    @contextmanager
    def operator(self):
        """Accept any filled cache slot as the action (demos: the operator is not limited to the VLM's candidates)."""
        self._operator = True
        try:
            yield self
        finally:
            self._operator = False

    @property
    def cache_size(self) -> int:
        return len(self.cache)

    # -------------------------------------------------------------------- candidates
    def _scene(self, td: TensorDictBase, b: int, i: int) -> tuple[torch.Tensor | None, Scene | None]:
        objects, state = td.get(self.objects_key, None), td.get(STATE_KEY, None)
        image = td.get(VLM_IMAGE_KEY, None)  # rendered for the VLM; else the Q-function's pixels
        image = td.get(IMAGE_KEY, None) if image is None else image
        scene = None
        if objects is not None and state is not None:
            scene = Scene(objects.reshape(b, *objects.shape[-2:])[i], state.reshape(b, -1)[i])
        img = None if image is None else image.reshape(b, *image.shape[-3:])[i]
        return img, scene

    def _due(self, i: int) -> bool:
        """Whether env ``i`` refreshes its candidates at its current decision (GetCandidates)."""
        return (self._t[i] - 1) % self.t_vlm == 0 or not self._prev[i]

    def _get_candidates(self, td: TensorDictBase, b: int, envs: Sequence[int]) -> dict[int, list[int]]:
        """GetCandidates of Algorithm 2 for the envs ``envs`` at their decisions ``self._t[i]``.

        The due envs' VLM requests go out together. While the cache has free slots they propose
        and their new prompts join it in env order; an env whose proposals all found the cache
        full meanwhile, or every env once it is full, selects from the cache.
        """
        if self.vlm_free:
            # VLM-free deployment: every cached prompt is a candidate and the VLM is never asked.
            slots = [s for s, p in enumerate(self.cache) if p] or self.cache.add([self.instruction])
            return {i: list(slots) for i in envs}
        out = {i: self._prev[i] for i in envs if not self._due(i)}
        due = [i for i in envs if self._due(i)]
        seen = {i: self._scene(td, b, i) for i in due}
        select = list(due)
        if due and not self.cache.full:
            proposals = self.vlm.propose_batch(
                [seen[i][0] for i in due], self.instruction, self.max_candidates, scenes=[seen[i][1] for i in due]
            )
            select = []
            for i, props in zip(due, proposals):
                if isinstance(props, VLMFault):
                    out[i] = self._fallback(i, props)
                    continue
                for p in props:
                    if self.cache.slot(p) is None and not self.cache.full:
                        self.cache[self.cache.index("")] = p
                slots = [s for s in (self.cache.slot(p) for p in props) if s is not None]
                if slots:
                    out[i] = slots
                else:
                    select.append(i)  # every proposal was new and the cache filled up: select instead
        if select:
            cache = [p for p in self.cache if p]
            chosen = self.vlm.select_batch(
                [seen[i][0] for i in select], self.instruction, cache, self.max_candidates, scenes=[seen[i][1] for i in select]
            )
            for i, c in zip(select, chosen):
                out[i] = self._fallback(i, c) if isinstance(c, VLMFault) else [self.cache.slot(p) for p in c]
        return out

    def _fallback(self, i: int, fault: VLMFault) -> list[int]:
        """Env ``i``'s candidates after a faulted request (see the module docstring)."""
        self.faults[fault.kind] = self.faults.get(fault.kind, 0) + 1
        if self._prev[i]:
            kind, slots = "previous_candidates", list(self._prev[i])
        else:
            instruction = " ".join(self.instruction.split())
            slot = self.cache.slot(instruction)
            if slot is None and not self.cache.full:
                slot = self.cache.add([instruction])[0]
            if slot is not None:
                kind, slots = "instruction", [slot]
            else:
                kind, slots = "cache_head", [s for s, p in enumerate(self.cache) if p][: self.max_candidates]
        self.fallbacks[kind] = self.fallbacks.get(kind, 0) + 1
        return slots

    def _write(self, td: TensorDictBase, b: int, envs: Sequence[int]) -> TensorDictBase:
        shape = td.batch_size
        old = td.get(self.mask_key, None)
        mask = (
            old.reshape(b, -1).clone()
            if old is not None and old.shape[-1] == self.cache_size
            else torch.zeros(b, self.cache_size, dtype=torch.bool, device=td.device)
        )
        for i, slots in self._get_candidates(td, b, list(envs)).items():
            self._prev[i] = slots
            mask[i] = False
            mask[i, slots] = True
        td.set(self.mask_key, mask.reshape(*shape, self.cache_size))
        offered = [[self.cache[s] for s in self._prev[i]] for i in range(b)]
        set_strings(td, self.candidates_key, [CANDIDATE_SEPARATOR.join(o) for o in offered])
        if ORACLE_PROMPT_KEY in td.keys():
            oracle = prompts_from(td.get(ORACLE_PROMPT_KEY), b)
            hit = [oracle[i] in offered[i] for i in range(b)]
            td.set((DIAGNOSTICS_KEY, ORACLE_IN_CANDIDATES), torch.tensor(hit, device=td.device).reshape(shape))
        return td

    @property
    def num_vlm_calls(self) -> int:
        """The proposer's own call count (every propose/select)."""
        return self.vlm.num_calls

    def candidates(self, env: int = 0) -> list[str]:
        """The prompts currently offered to env ``env``."""
        return [self.cache[s] for s in self._prev[env]]

    # -------------------------------------------------------------------- TorchRL hooks
    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        b = int(tensordict_reset.batch_size.numel())
        # A collector resets an env in the same call as its episode's last step; a checkpoint
        # written at that episode boundary must hold the state *before* this reset's proposals.
        self.state_before_reset = copy.deepcopy(self.get_extra_state())
        if len(self._t) != b:
            self._t, self._prev = [1] * b, [[] for _ in range(b)]
        mask = None if tensordict is None else tensordict.get("_reset", None)
        envs = list(range(b)) if mask is None else mask.reshape(-1).nonzero().squeeze(-1).tolist()
        for i in envs:
            self._t[i], self._prev[i] = 1, []
        return self._write(tensordict_reset, b, envs)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        b = int(next_tensordict.batch_size.numel())
        for i in range(b):
            self._t[i] += 1
        return self._write(next_tensordict, b, range(b))

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(self.action_key)
        b = int(action.numel())
        if not self._prev or len(self._prev) != b:
            raise RuntimeError("SemanticActionSpace: step before reset")
        slots = action.reshape(-1).tolist()
        for i, a in enumerate(slots):
            if not 0 <= a < self.cache_size:
                raise IndexError(f"action {a} of env {i} is outside the cache [0, {self.cache_size})")
            if self._operator and self.cache[a]:
                continue
            if a not in self._prev[i]:
                raise ValueError(
                    f"action {a} ({self.cache[a]!r}) is not a candidate of env {i}: {[(s, self.cache[s]) for s in self._prev[i]]}"
                )
        set_strings(tensordict, self.prompt_key, [self.cache[a] for a in slots])
        return tensordict

    def transform_input_spec(self, input_spec: Composite) -> Composite:
        """The outer action is a slot index ``Categorical(k)``; the prompt text below it is ours to write."""
        input_spec = input_spec.clone()
        actions = input_spec["full_action_spec"]
        shape, dev = actions.shape, actions.device
        if self.prompt_key in actions.keys(True):
            del actions[self.prompt_key]
        actions[self.action_key] = Categorical(self.cache_size, shape=shape, device=dev)
        return input_spec

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        shape, dev = observation_spec.shape, observation_spec.device
        observation_spec[self.mask_key] = Binary(n=self.cache_size, shape=(*shape, self.cache_size), dtype=torch.bool, device=dev)
        observation_spec[self.candidates_key] = NonTensor(shape=shape, example_data="a | b", device=dev)
        if ORACLE_PROMPT_KEY in observation_spec.keys():
            observation_spec[DIAGNOSTICS_KEY, ORACLE_IN_CANDIDATES] = Categorical(2, shape=shape, dtype=torch.bool, device=dev)
        return observation_spec

    # -------------------------------------------------------------------- persistence
    def get_extra_state(self) -> dict:
        return {
            "cache": list(self.cache),
            "t": list(self._t),
            "prev": [list(p) for p in self._prev],
            "vlm": self.vlm.state_dict(),
            "faults": dict(self.faults),
            "fallbacks": dict(self.fallbacks),
        }

    def set_extra_state(self, state: dict) -> None:
        if len(state["cache"]) != self.cache_size:
            raise ValueError(f"saved cache has {len(state['cache'])} slots, this one {self.cache_size}")
        self.cache[:] = state["cache"]  # in place: a caller may hold the list
        self._t, self._prev = list(state["t"]), [list(p) for p in state["prev"]]
        self.vlm.load_state_dict(state["vlm"])
        self.faults, self.fallbacks = dict(state.get("faults", {})), dict(state.get("fallbacks", {}))

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(cache={self.cache.filled}/{self.cache_size}, max_candidates={self.max_candidates}, "
            f"t_vlm={self.t_vlm}, vlm={type(self.vlm).__name__})"
        )
