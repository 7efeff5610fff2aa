"""EpisodeSchedule: which episode (and seed) each env slot plays next, shared by every base env of a run.

Episodes then depend on the schedule only, not on which worker runs them or in which order: a
collector over N workers plays the same episodes as one env playing them one after another, and a
resumed run restarts each slot at the episode it was playing. ``ManiSkillEnv`` and ``RobotEnv`` mix
it in; a robot's ``reset`` receives the seed (a sim lays its layout out from it, a person may ignore it).
"""

from __future__ import annotations

import torch


class EpisodeSchedule:
    """Mixin for a TorchRL ``EnvBase`` with ``num_envs`` slots and ``slot_offset`` (its first among all of a run's)."""

    num_envs: int
    slot_offset: int

    def _init_schedule(self, batch: torch.Size) -> None:
        self._next_seed: int | None = None
        self._schedule: tuple[int, list[int], int] | None = None
        self._episode = torch.full((*batch, 1), -1, dtype=torch.long, device=self.device)
        self._episode_seed = self._episode.clone()

    def schedule_episodes(self, base_seed: int, next_index, stride: int) -> None:
        """From the next reset on, slot ``g`` (``slot_offset + i``) plays episodes
        ``next_index[g], next_index[g] + stride, ...``, episode ``e`` reset with seed ``base_seed + e``.

        ``next_index`` lists every slot of the run (a ``ParallelEnv`` sends the same arguments to
        all its workers; each takes its own slots), so a resumed run can restart each slot at the
        episode it was playing.
        """
        mine = [int(next_index[self.slot_offset + i]) for i in range(self.num_envs)]
        if int(stride) < 1:
            raise ValueError(f"stride must be >= 1, got {stride}")
        self._schedule = (int(base_seed), mine, int(stride))

    def _scheduled_seeds(self, slots: list[int]):
        """Advance the schedule for the slots being reset; the seed(s) to reset them with."""
        base, nxt, stride = self._schedule
        seeds = []
        for i in slots:
            e = nxt[i]
            nxt[i] += stride
            self._episode.view(-1)[i] = e
            self._episode_seed.view(-1)[i] = base + e
            seeds.append(base + e)
        return seeds[0] if self.num_envs == 1 else seeds

    def _reset_seed(self, slots: list[int]):
        """The seed(s) the next reset uses: the schedule's, else one ``set_seed`` asked for (once), else None."""
        seed, self._next_seed = self._next_seed, None
        return self._scheduled_seeds(slots) if self._schedule is not None else seed

    def _set_seed(self, seed: int | None) -> None:
        # Applied on the next reset (ManiSkill then derives every later episode seed from it).
        # An explicit seed ends an episode schedule.
        self._next_seed = None if seed is None else int(seed)
        self._schedule = None
        self._episode.fill_(-1)
        self._episode_seed.fill_(-1)
