"""SkillVLA: a language-conditioned policy made of the scripted skills and an explicit grammar.

It stands in for a real VLA where a fast, transparent prior is wanted (tests, CI, ablations):
each prompt is parsed by :mod:`sarl_torchrl.vla.grammar` and grounded on the current scene,
then run by the closed-loop controllers of :mod:`sarl_torchrl.envs.skills`. What it does with
words it does not know, with two-object and compound prompts is the grammar's *grounding model*
(see that module): atomic prompts work, composite instructions fall into wrong modes.

It is closed-loop, so its chunk is one action (``chunk_size=1``); VLATransform re-queries it
every base step. A prompt's skill program starts at the first query after :meth:`reset` (which
VLATransform calls at each new decision) or when the prompt changes; once finished, the arm
holds still with the last gripper command. ``action_noise`` adds seeded Gaussian noise to the
pose part of each action (the gripper command stays clean).
"""

from __future__ import annotations

import torch

from ..envs import skills as S
from . import grammar as G
from .base import VLA


class _Program:
    def __init__(self, skills: list[S.Skill]):
        self.skills, self.k = skills, 0
        self.grip = None

    def step(self, state: torch.Tensor, objects: torch.Tensor, grip: float) -> torch.Tensor:
        s, o = state[None], objects[None]
        if self.k < len(self.skills):
            a, done = self.skills[self.k].step(s, o)
            if bool(done[0]):
                self.k += 1
                if self.k < len(self.skills):
                    self.skills[self.k].start(s, o)
            self.grip = float(a[0, 6])
            return a[0]
        a = torch.zeros(7, device=state.device)
        a[6] = grip if self.grip is None else self.grip
        return a

    @property
    def done(self) -> bool:
        return self.k >= len(self.skills)


class SkillVLA(VLA):
    """Grammar + grounding + scripted skills behind the :class:`~sarl_torchrl.vla.base.VLA` API.

    Args:
        action_noise: std of Gaussian noise on the 6 pose dims of every action (0 = none).
        seed: seed of the noise generator (the policy is otherwise deterministic).
        confusions: ``False`` grounds two-object prompts exactly (pick the object, then place);
            the default keeps the documented attention confusion.
    """

    def __init__(self, *, action_noise: float = 0.0, seed: int = 0, confusions: bool = True):
        super().__init__(action_dim=7, chunk_size=1)
        self.action_noise, self.confusions, self.seed = float(action_noise), bool(confusions), int(seed)
        self._gen = torch.Generator().manual_seed(self.seed)
        self._programs: list[_Program | None] = []
        self._prompts: list[str | None] = []

    def reset(self, mask: torch.Tensor | None = None) -> None:
        if mask is None:
            self._programs = [None] * len(self._programs)
            self._prompts = [None] * len(self._prompts)
            return
        for i in mask.reshape(-1).nonzero().flatten().tolist():
            if i < len(self._programs):
                self._programs[i], self._prompts[i] = None, None

    def act(self, state, objects, prompts, noise=None, **inputs):
        b = state.shape[0]
        if len(self._programs) != b:
            self._programs, self._prompts = [None] * b, [None] * b
        out = torch.zeros(b, 1, 7, device=state.device)
        for i in range(b):
            s, o = state[i].float().cpu(), objects[i].float().cpu()
            if self._programs[i] is None or self._prompts[i] != prompts[i]:
                prog = _Program(G.program(G.parse(prompts[i]), s, o, confusions=self.confusions))
                prog.skills[0].start(s[None], o[None])
                self._programs[i], self._prompts[i] = prog, prompts[i]
            grip = S.GRIP_OPEN if s[7] > S.OPEN_WIDTH - 0.01 else S.GRIP_CLOSE
            out[i, 0] = self._programs[i].step(s, o, grip).to(state.device)
        if self.action_noise > 0:
            eps = torch.randn(b, 1, 6, generator=self._gen) * self.action_noise
            out[..., :6] = (out[..., :6] + eps.to(out.device)).clamp(-1, 1)
        return out

    def active_skill(self, i: int = 0) -> S.Skill | None:
        """The skill env ``i`` is running now (None before the first query or once done)."""
        p = self._programs[i] if i < len(self._programs) else None
        return None if p is None or p.done else p.skills[p.k]

    def program_done(self) -> list[bool]:
        return [p is not None and p.done for p in self._programs]
