"""Demo ingestion: an operator's prompt sequences, executed by the VLA, seed the buffer and cache.

The paper's demonstrations (``train.human_demos``) are prompt sequences an operator gives the VLA
("periodic language instructions"): each prompt joins the prompt cache, each decision becomes a
transition like any other (the stored next-state mask is still the VLM's candidate set, so
the target is the one the learner will act under). The operator may send prompts the VLM did not
offer; :meth:`SemanticActionSpace.operator` lets those through.
"""

from __future__ import annotations

from typing import Callable, Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase

from ..envs.oracle import next_prompt, oracle_prompts
from .replay import transition


class OperatorPolicy(TensorDictModuleBase):
    """Sends episode ``i``'s prompt sequence as cache slots, one prompt per decision.

    A sequence of strings is open loop (the last prompt repeats). A closed-loop oracle's
    :class:`~sarl_torchrl.envs.oracle.PromptStep` list is what an operator watching the robot
    does: at each decision the first step not yet done in the current state (``scene_of()``
    returns the unwrapped env it reads), so a missed pick is given again.
    """

    def __init__(
        self, space, sequences: Sequence[Sequence] | Callable[[int], Sequence], scene_of: Callable[[], object] | None = None
    ):
        super().__init__()
        self.space, self.sequences, self.scene_of = space, sequences, scene_of
        self.in_keys, self.out_keys = ["episode_index", "step_count"], ["action"]
        self._episode, self._steps = None, []

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        e, t = int(td.get("episode_index")), int(td.get("step_count"))
        if e != self._episode:  # a new episode: its prompts join the cache
            seq = self.sequences
            self._steps = list(seq(e) if callable(seq) else seq[e % len(seq)])
            if not self._steps:
                raise ValueError("a demo needs at least one prompt")
            closed = not all(isinstance(x, str) for x in self._steps)
            if closed and self.scene_of is None:
                raise ValueError("a closed-loop demo (PromptSteps) needs scene_of, the env it reads")
            self._episode = e
            self.space.cache.add(oracle_prompts(self._steps))
        prompt = next_prompt(self._steps, self.scene_of() if self.scene_of is not None else None, t)
        slot = self.space.cache.add([prompt])[0]  # already cached: its slot
        td.set("action", torch.tensor(slot))
        return td


def collect_demos(
    env: EnvBase,
    space,
    sequences: Sequence[Sequence] | Callable[[int], Sequence],
    episodes: int,
    base_seed: int,
    scene_of: Callable[[], object] | None = None,
) -> tuple[list[TensorDictBase], list[bool]]:
    """Run demo episodes ``0..episodes-1`` (episode ``i`` reset from ``base_seed + i``) through the
    collector every run uses; returns their transitions and whether each succeeded.

    ``sequences`` is a list of prompt lists (one per episode, cycled) or a callable giving the
    list for episode ``i`` (e.g. from the scene, as an operator looking at it would). After its
    last prompt an episode repeats it until done, as the operator would wait; a list of
    PromptSteps is followed closed loop instead, reading ``scene_of()`` (see :class:`OperatorPolicy`).
    ``env`` is one env (its episodes run one after another) with a ``StepCounter``.
    """
    from ..episodes import EpisodeCollector

    out, successes = [], []
    stream = EpisodeCollector(env, OperatorPolicy(space, sequences, scene_of), base_seed=int(base_seed))
    try:
        with space.operator():
            while len(successes) < episodes:
                batch, finished = stream.step()
                out.append(transition(batch[0], "demo"))
                successes += [f["success"] for f in finished]
    finally:
        stream.shutdown()
    return out, successes
