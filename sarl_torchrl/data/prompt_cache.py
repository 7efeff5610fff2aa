"""SARL's prompt cache C: the k prompts a semantic action indexes (paper, "In-practice Optimizations").

One object, handed explicitly to what reads it: the prompt space
(:class:`~sarl_torchrl.transforms.prompt_space.SemanticActionSpace`, which fills it from the
VLM), a Q head that embeds the prompts (``outer_policy.q_head=prompt_embedding``), and the
checkpoint (through the prompt space's state). A list of k strings, ``""`` for a free slot, so a
slot's text is ``cache[slot]``.
"""

from __future__ import annotations

from contextlib import contextmanager
from typing import Iterable, Sequence


class PromptCache(list):
    """k prompt slots (``""`` = free). ``PromptCache(k)`` is empty; ``PromptCache(list_of_k)`` holds those."""

    def __init__(self, slots: int | Iterable[str]):
        super().__init__([""] * slots if isinstance(slots, int) else slots)
        if len(self) < 1:
            raise ValueError("the prompt cache needs at least one slot")

    @property
    def filled(self) -> int:
        return sum(1 for p in self if p)

    @property
    def full(self) -> bool:
        return self.filled >= len(self)

    def slot(self, prompt: str) -> int | None:
        """The slot holding ``prompt``, or None."""
        try:
            return self.index(prompt)
        except ValueError:
            return None

    def add(self, prompts: Sequence[str]) -> list[int]:
        """Put prompts (whitespace-normalised) into free slots unless cached already; returns their slots."""
        slots = []
        for p in prompts:
            p = " ".join(p.split())
            if not p:
                raise ValueError("empty prompt")
            i = self.slot(p)
            if i is None:
                if self.full:
                    raise ValueError(f"prompt cache is full ({len(self)}); cannot add {p!r}")
                i = self.index("")
                self[i] = p
            slots.append(i)
        return slots

    @contextmanager
    def trial(self, keep: bool = False):
        """A block whose new prompts are dropped afterwards unless ``keep`` (an evaluation pass:
        ``eval.grow_cache`` keeps the primary pass's), so the cache goes on as it was."""
        before = list(self)
        try:
            yield self
        finally:
            if not keep:
                self[:] = before
