"""The files a SARL training run and the console share in the run directory (no shared memory, no sockets).

Why files: a run and the person watching it are separate processes that start, stop and resume on their
own; a file survives either side going away, and a resumed run finds what was written while it was down.

- ``decisions.jsonl`` (the run appends): per decision, the episode, the decision's index in it, the
  candidates with their Q-values and probabilities, and the prompt chosen.
- ``pause`` (the console creates / removes): while it exists the run waits before its next decision.
- ``labels/`` (``env.reward_mode=operator``): see :mod:`~sarl_torchrl.transforms.operator_reward`.
"""

from __future__ import annotations

import json
import time
from collections import deque
from pathlib import Path

import torch
from tensordict import TensorDictBase

DECISIONS, PAUSE = "decisions.jsonl", "pause"


class DecisionLog:
    """Appends each decision of a collector batch to ``<out>/decisions.jsonl`` (see the module docstring)."""

    def __init__(self, out: str | Path, cache):
        self.path, self.cache = Path(out) / DECISIONS, cache

    def write(self, batch: TensorDictBase, training_episode: int) -> None:
        lines = []
        for g in range(batch.shape[0]):
            td = batch[g]
            mask = td.get("action_mask").bool().reshape(-1)
            probs = td.get("action_probs").reshape(-1) if "action_probs" in td.keys() else None
            q = td.get("action_values").reshape(-1) if "action_values" in td.keys() else None
            slots = torch.nonzero(mask).flatten().tolist()
            chosen = int(td.get("action"))
            lines.append(
                json.dumps(
                    {
                        "training_episode": int(training_episode),
                        "episode_index": int(td.get("episode_index")),
                        "decision": int(td.get("step_count")) if "step_count" in td.keys() else None,
                        "candidates": [
                            {
                                "prompt": self.cache[s],
                                "q": None if q is None else round(float(q[s]), 4),
                                "p": None if probs is None else round(float(probs[s]), 4),
                            }
                            for s in slots
                        ],
                        "chosen": self.cache[chosen],
                        "reward": float(td.get(("next", "reward")).sum()),
                    }
                )
            )
        with open(self.path, "a") as f:
            f.write("\n".join(lines) + "\n")


def read_decisions(out: str | Path, last: int = 20) -> list[dict]:
    """The last ``last`` decisions a run logged (none before its first)."""
    path = Path(out) / DECISIONS
    if not path.exists():
        return []
    with open(path) as f:  # the page polls this every 2 s: keep only the tail while reading, not the whole log
        lines = deque(f, maxlen=last)
    return [json.loads(x) for x in lines if x.strip()]


def wait_while_paused(out: str | Path, poll_s: float = 0.5, on_wait=None) -> float:
    """Sleep while ``<out>/pause`` exists; the seconds waited (``on_wait()`` once when it starts)."""
    flag, t0 = Path(out) / PAUSE, time.monotonic()
    if flag.exists() and on_wait is not None:
        on_wait()
    while flag.exists():
        time.sleep(poll_s)
    return time.monotonic() - t0


def set_paused(out: str | Path, paused: bool) -> None:
    flag = Path(out) / PAUSE
    if paused:
        flag.write_text(str(time.time()))
    else:
        flag.unlink(missing_ok=True)
