"""The proposer interface SARL restricts its prompt space with (paper Section 4.2, Algorithm 2).

A VLM is asked, from the current image and the task instruction, either for ``n`` candidate
prompts in its own words (:meth:`VLM.propose`, the cache-filling phase) or for ``n`` prompts
chosen from the prompt cache (:meth:`VLM.select`, once the cache is full). The ICL-VLM baseline
instead asks it for the one command to send next, given the episode's earlier turns
(:meth:`VLM.next_prompt`). Several envs' requests go out together through
:meth:`VLM.propose_batch` / :meth:`VLM.select_batch`. Every public call is
counted in :attr:`VLM.num_calls`, so a run can show where its VLM queries went (acting, never TD
backups).

``scene`` is an optional, structured view of the same observation: the object rows
``("observation", "objects")`` ``[N, 12]`` and proprio ``("observation", "state")`` ``[8]``.
The offline :class:`~sarl_torchrl.vlm.scripted.SceneVLM` perceives the scene from it (colours,
shapes, rough positions, what is in the gripper). A VLM that sees pixels reads one number of it at
most: the robot's own gripper-opening reading (:func:`gripper_reading_m`), which a request to a
real VLM carries as a line of text, because an open hand hanging over a cube looks like a grasp in
the image. None may read success predicates or oracle plans.
"""

from __future__ import annotations

import copy
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch


def call_seed(seed: int, k: int) -> int:
    """The seed of a VLM's call ``k`` (31 bits: what every server accepts). A VLM with
    ``seeds_per_call`` draws call ``k``'s randomness from it, and ChatVLM sends it as the request's
    ``seed``: so a VLM served by ``sarl serve-vlm`` answers exactly as it does in-process."""
    return int(np.random.SeedSequence([int(seed), int(k)]).generate_state(1)[0]) & 0x7FFFFFFF


#: Kinds of VLM faults a run survives (``summary.json`` counts them).
FAULT_KINDS = ("timeout", "http_error", "malformed", "empty", "oversized", "not_in_cache", "invalid_prompt")


class VLMFault(RuntimeError):
    """A VLM request that gave no usable answer (a timeout, an HTTP error after the client's
    retries, or a reply that fails validation). Callers fall back and go on; ``kind`` is one of
    :data:`FAULT_KINDS`."""

    def __init__(self, kind: str, detail: str = ""):
        if kind not in FAULT_KINDS:
            raise ValueError(f"unknown VLM fault kind {kind!r}; known: {FAULT_KINDS}")
        super().__init__(f"VLM fault ({kind}){': ' + detail if detail else ''}")
        self.kind, self.detail = kind, detail


@dataclass
class Scene:
    """What a VLM can see, as tensors for one env: object rows ``[N, 12]`` and proprio ``[8]``."""

    objects: torch.Tensor
    state: torch.Tensor


def gripper_reading_m(scene: "Scene | None") -> float | None:
    """The gripper opening of proprio ``state[7]`` (m), rounded to 0.1 mm as a request's text
    carries it (so a served VLM reads the number the in-process one reads); None without proprio."""
    if scene is None or scene.state is None or scene.state.numel() < 8:
        return None
    w = float(scene.state.reshape(-1)[7])
    return None if w != w else float(f"{w * 1000:.1f}") / 1000  # NaN: no reading; else what the text says


@dataclass
class Turn:
    """One earlier ICL turn: the command sent and what the VLM saw when it sent it."""

    prompt: str
    image: torch.Tensor | None = None
    scene: Scene | None = None


class VLM(ABC):
    """Candidate proposer. Subclasses implement :meth:`_propose` and :meth:`_select`.

    ``needs_image``: whether it reads the rendered image (a run then renders one at every
    decision, at ``vlm.image_resolution``); SceneVLM reads the object rows instead.
    """

    needs_image = False
    #: Whether it reads the scene's object rows (``Scene.objects``): SceneVLM does (the simulator's, a
    #: privileged part that ``env.observation=camera`` refuses); a VLM that sees images reads none.
    reads_objects = False
    #: Draw call k's randomness from ``call_seed(self.seed, k)`` through ``self.reseed`` (stateless
    #: per call: the same answers in-process and behind a server that honours the request seed).
    seeds_per_call = False

    def __init__(self):
        self.num_calls = 0

    def _count_call(self) -> None:
        self.num_calls += 1
        if self.seeds_per_call:
            self.reseed(call_seed(self.seed, self.num_calls))

    def propose(self, image: torch.Tensor | None, instruction: str, n: int, scene: Scene | None = None) -> list[str]:
        """Up to ``n`` distinct prompts, open-ended (they may join the prompt cache)."""
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        self._count_call()
        out = _distinct(self._propose(image, instruction, n, scene))[:n]
        if not out:
            raise RuntimeError(f"{type(self).__name__}.propose returned no prompt")
        return out

    def select(
        self, image: torch.Tensor | None, instruction: str, cache: Sequence[str], n: int, scene: Scene | None = None
    ) -> list[str]:
        """Up to ``n`` distinct prompts, each an entry of ``cache``."""
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        cache = [c for c in cache if c]
        if not cache:
            raise ValueError("select needs a non-empty cache")
        self._count_call()
        out = _distinct(self._select(image, instruction, cache, n, scene))[:n]
        foreign = [p for p in out if p not in cache]
        if foreign:
            raise RuntimeError(f"{type(self).__name__}.select returned prompts outside the cache: {foreign}")
        if not out:
            raise RuntimeError(f"{type(self).__name__}.select returned no prompt")
        return out

    def propose_batch(
        self, images: Sequence[torch.Tensor | None], instruction: str, n: int, scenes: Sequence[Scene | None] | None = None
    ) -> list[list[str] | VLMFault]:
        """:meth:`propose` for several envs at once (one request each, counted each); an env
        whose request faulted gets its :class:`VLMFault` in place of prompts.

        The default asks one after another; a VLM behind an endpoint overrides it to send the
        requests concurrently or as one batched call.
        """
        scenes = [None] * len(images) if scenes is None else list(scenes)
        return [_or_fault(self.propose, img, instruction, n, scene=sc) for img, sc in zip(images, scenes)]

    def select_batch(
        self,
        images: Sequence[torch.Tensor | None],
        instruction: str,
        cache: Sequence[str],
        n: int,
        scenes: Sequence[Scene | None] | None = None,
    ) -> list[list[str] | VLMFault]:
        """:meth:`select` for several envs at once (see :meth:`propose_batch`)."""
        scenes = [None] * len(images) if scenes is None else list(scenes)
        return [_or_fault(self.select, img, instruction, cache, n, scene=sc) for img, sc in zip(images, scenes)]

    def next_prompt(
        self, image: torch.Tensor | None, instruction: str, history: Sequence["Turn"], scene: Scene | None = None
    ) -> str:
        """The single command to send next, given the episode's earlier turns (the ICL-VLM baseline)."""
        self._count_call()
        out = _distinct([self._next_prompt(image, instruction, list(history), scene)])
        if not out:
            raise RuntimeError(f"{type(self).__name__}.next_prompt returned no prompt")
        return out[0]

    def _next_prompt(self, image, instruction: str, history: list["Turn"], scene: Scene | None) -> str:
        raise NotImplementedError(f"{type(self).__name__} does not implement next_prompt (the ICL-VLM baseline)")

    @abstractmethod
    def _propose(self, image, instruction: str, n: int, scene: Scene | None) -> list[str]: ...

    @abstractmethod
    def _select(self, image, instruction: str, cache: list[str], n: int, scene: Scene | None) -> list[str]: ...

    def fork(self) -> "VLM":
        """An independent copy in the same state (randomness included), for evaluation passes:
        what the fork draws or counts leaves this VLM untouched. A VLM holding a connection
        overrides it to share the client and copy only its state."""
        return copy.deepcopy(self)

    def close(self) -> None:  # noqa: B027 - not abstract: most VLMs hold nothing to close
        """Release what the VLM holds (a client's connections); called once by the command that
        made it (:mod:`~sarl_torchrl.utils.lifecycle`), not by its forks, which share it."""

    # Resumable runs save and restore the proposer's randomness with the rest of the state.
    def state_dict(self) -> dict:
        return {"num_calls": self.num_calls}

    def load_state_dict(self, state: dict) -> None:
        self.num_calls = int(state["num_calls"])


def _or_fault(call, *args, **kwargs):
    try:
        return call(*args, **kwargs)
    except VLMFault as fault:
        return fault


def _distinct(prompts: Sequence[str]) -> list[str]:
    seen: list[str] = []
    for p in prompts:
        p = " ".join(str(p).split())
        if p and p not in seen:
            seen.append(p)
    return seen
