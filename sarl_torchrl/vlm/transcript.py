"""The record of every VLM exchange (``<out>/vlm_transcript.jsonl``), and reading it back.

One JSON line per request: which stream made it (``train``, or an evaluation fork ``eval-j``),
its call index ``k`` in that stream, the kind (``propose`` / ``select`` / ``next``), the text
sent, the SHA-256 of each image sent, the seed, the raw reply, what validation made of it (the
prompts, or the fault kind), latency and token counts. No header, key or secret is ever written.
A run that resumes from a checkpoint makes the calls after it again and appends them: the last
line of a ``(stream, k)`` is the one the finished run used (:func:`load_transcript`).
"""

from __future__ import annotations

import json
import threading
from pathlib import Path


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
