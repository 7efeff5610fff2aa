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
from torchrl.envs import EnvBase
from torchrl.envs.utils import step_mdp

from .replay import transition


def collect_demos(env: EnvBase, space, sequences: Sequence[Sequence[str]] | Callable[[int], Sequence[str]], episodes: int,
                  seed_of: Callable[[int], int]) -> tuple[list[TensorDictBase], list[bool]]:
    """Run ``episodes`` demo episodes; returns their transitions and whether each succeeded.

    ``sequences`` is a list of prompt lists (one per episode, cycled) or a callable giving the
    list for episode ``i`` (e.g. from the scene, as an operator looking at it would). After its
    last prompt an episode repeats it until done, as the operator would wait.
    """
    out, successes = [], []
    for i in range(episodes):
        env.set_seed(seed_of(i))
        td = env.reset()
        prompts = list(sequences(i) if callable(sequences) else sequences[i % len(sequences)])
        if not prompts:
            raise ValueError("a demo needs at least one prompt")
        slots = space.add_prompts(prompts)
        t, success = 0, False
        with space.operator():
            while True:
                td.set("action", torch.tensor(slots[min(t, len(slots) - 1)]))
                td = env.step(td)
                out.append(transition(td, "demo"))
                t += 1
                if bool(td["next", "done"].all()):
                    success = bool(td["next", "success"].all()) if ("next", "success") in td.keys(True) else False
                    break
                td = step_mdp(td)
        successes.append(success)
    return out, successes
