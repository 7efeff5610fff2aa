"""The record of every VLM exchange (``<out>/vlm_transcript.jsonl``), and reading it back.

One JSON line per request: which stream made it (``train``, or an evaluation fork ``eval-j``),
its call index ``k`` in that stream, the kind (``propose`` / ``select`` / ``next``), the text
sent, the SHA-256 of each image sent, the seed, the raw reply, what validation made of it (the
prompts, or the fault kind), latency and token counts. No header, key or secret is ever written.
A run that resumes from a checkpoint makes the calls after it again and appends them: the last
line of a ``(stream, k)`` is the one the finished run used (:func:`load_transcript`).
"""

from __future__ import annotations

import copy
import json
import threading
from pathlib import Path


class TranscriptStreams:
    """How ChatVLM and ReplayVLM number their calls, so a replay finds each recorded answer:
    training's calls are stream ``train``; the j-th fork (an evaluation pass) is ``eval-j``, its
    calls continuing the count it was forked at. Mixed in before :class:`~sarl_torchrl.vlm.base.VLM`."""

    stream = "train"
    _forks = 0

    def fork(self):
        """Same connection or recording, its own stream ``eval-j`` (evaluation passes)."""
        self._forks += 1
        twin = copy.copy(self)
        twin.stream, twin._forks = f"eval-{self._forks}", 0
        twin._forked()
        return twin

    def _forked(self) -> None:
        """Reset what a fork must not share (counters)."""

    def state_dict(self) -> dict:
        return {**super().state_dict(), "forks": self._forks}

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self._forks = int(state.get("forks", 0))


class TranscriptWriter:
    """Appends exchanges to a JSONL file, one flushed line each (safe across threads)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()

    def write(self, entry: dict) -> None:
        line = json.dumps(entry, sort_keys=True)
        with self._lock, self.path.open("a") as f:
            f.write(line + "\n")
            f.flush()


def load_transcript(path: str | Path) -> dict[tuple[str, int], dict]:
    """``{(stream, k): entry}``, the last line of each key winning (see the module docstring)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"vlm.transcript={path}: no such transcript")
    out: dict[tuple[str, int], dict] = {}
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            e = json.loads(line)
            out[(str(e["stream"]), int(e["k"]))] = e
        except (ValueError, KeyError) as err:
            raise ValueError(f"{path}:{n}: not a transcript line ({err})") from None
    return out
