"""ReplayVLM: answers a run's VLM calls from a transcript, offline (``vlm=replay vlm.transcript=PATH``).

A run made with a paid or remote VLM (:class:`~sarl_torchrl.vlm.chat.ChatVLM`) is reproduced
exactly: call ``k`` of stream ``s`` (training ``train``, evaluation forks ``eval-j``, numbered
as ChatVLM numbers them) gets the recorded answer, or the recorded fault. The request text it
would send must equal the recorded one, so a run that has diverged from the recording (another
task, seed or cache) stops with an error instead of being answered wrongly. Checkpoints resume
mid-transcript: the call counter is the VLM's state.
"""

from __future__ import annotations

from pathlib import Path

from .base import VLM, VLMFault, gripper_reading_m
from .prompts import render
from .transcript import TranscriptStreams, load_transcript


class ReplayVLM(TranscriptStreams, VLM):
    """See the module docstring. ``transcript``: a ``vlm_transcript.jsonl`` of an earlier run;
    ``gripper_reading``: the recording's ChatVLM sent the gripper reading (as it does by default)."""

    needs_image = True

    def __init__(self, transcript: str | Path, seed: int = 0, stream: str = "train", gripper_reading: bool = True, **_ignored):
        super().__init__()
        if not transcript:
            raise ValueError("vlm=replay needs vlm.transcript=PATH (a vlm_transcript.jsonl of an earlier run)")
        self.path = Path(transcript)
        self._entries = load_transcript(self.path)
        self.stream = stream
        self.seed = int(seed)
        self.gripper_reading = bool(gripper_reading)

    def _answer(self, k: int, kind: str, text: str):
        entry = self._entries.get((self.stream, k))
        if entry is None:
            raise RuntimeError(
                f"vlm=replay: {self.path} has no call {k} of stream {self.stream!r}: "
                "this run goes past (or away from) the recorded one"
            )
        if entry["kind"] != kind or entry["text"] != text:
            raise RuntimeError(
                f"vlm=replay: call {k} of stream {self.stream!r} differs from the recording "
                f"({kind} vs recorded {entry['kind']}): the run has diverged from the recorded one"
            )
        if entry.get("fault"):
            return VLMFault(entry["fault"], "replayed")
        return entry["answer"]

    def _one(self, kind, text):
        out = self._answer(self.num_calls, kind, text)
        if isinstance(out, VLMFault):
            raise out
        return out

    def _grip(self, scene) -> float | None:
        return gripper_reading_m(scene) if self.gripper_reading else None

    def _propose(self, image, instruction, n, scene):
        return self._one("propose", render("open_ended", instruction, n, gripper_m=self._grip(scene)))

    def _select(self, image, instruction, cache, n, scene):
        return self._one("select", render("from_cache", instruction, n, cache, gripper_m=self._grip(scene)))

    def _next_prompt(self, image, instruction, history, scene):
        return self._one("next", render("icl", instruction, history=[t.prompt for t in history], gripper_m=self._grip(scene)))
