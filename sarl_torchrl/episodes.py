"""Episodes from a TorchRL collector: one decision per env per batch, over 1 or N env workers.

Every method's training and evaluation runs through :class:`EpisodeCollector`: a TorchRL
:class:`~torchrl.collectors.Collector` over the method's env stack with ``frames_per_batch`` = the
number of envs, so each batch is one decision of every env, and an env whose episode ends is reset
in the same round trip while the others go on. The env is one in-process stack or a ``ParallelEnv``
of worker processes (:func:`make_workers`), under transforms of the learner's process (SARL's prompt
space: one cache whatever the number of workers).

Which episode an env plays is data, not history: slot ``g`` of ``S`` plays episodes ``g, g + S, ...``
(:meth:`~sarl_torchrl.envs.maniskill.ManiSkillEnv.schedule_episodes`), each reset from its own seed,
and writes ``"episode_index"`` into every tensordict; the VLA's sampling restarts from each episode's
seed. So N workers play exactly the episodes one env plays one after another. What a collector does
not express (counting finished episodes for the schedule, random or on-policy by episode index:
:class:`ModePolicy`, gradient steps after each batch) the training scripts do around it; one decision
per batch keeps the paper's update-after-every-transition order for one worker.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass, field
from typing import Callable, Iterator

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector
from torchrl.data import Composite
from torchrl.envs import EnvBase, ParallelEnv
from torchrl.envs.utils import ExplorationType

from .utils.lifecycle import close_at_worker_exit, ignore_stop_signals, track
from .vla.base import prompts_from


def make_workers(make_worker: Callable[[int], EnvBase], num_workers: int) -> EnvBase:
    """``num_workers`` env stacks: the one stack in this process, or a ``ParallelEnv`` of them.

    ``make_worker(w)`` builds worker ``w``'s stack; for several workers it must be picklable
    (a module-level function with plain arguments, e.g. a ``functools.partial``).
    """
    if num_workers < 1:
        raise ValueError(f"num_workers must be >= 1, got {num_workers}")
    if num_workers == 1:
        return make_worker(0)
    # use_buffers=False: the parent then blocks on the workers' pipes; with shared buffers it
    # spin-polls and takes one of a 2-core machine's cores from the workers (benchmarks/parallel.py).
    # num_threads: left None, ParallelEnv sets this process to max(1, threads - num_workers) when its
    # workers start, so `threads=2 env.num_workers=2` would learn on one thread. Collection is
    # synchronous (the workers wait while the learner updates), so the learner keeps what `threads` says.
    owner = os.getpid()
    env = ParallelEnv(
        num_workers,
        [functools.partial(_worker, make_worker, w, owner) for w in range(num_workers)],
        use_buffers=False,
        num_threads=torch.get_num_threads(),
    )
    return track(env, close=lambda e: e.close(raise_if_closed=False))  # closed by the command if not before


def _worker(make_worker: Callable[[int], EnvBase], w: int, owner: int) -> EnvBase:
    """Worker ``w``'s stack. In its own process (TorchRL may also build one in the owner's, to read
    specs) it leaves Ctrl-C to the owner and closes what it opened (its VLA's connection) as it exits."""
    if os.getpid() != owner:
        ignore_stop_signals()
        close_at_worker_exit()
    return make_worker(w)


class ModePolicy(TensorDictModuleBase):
    """Acts with ``random`` for decisions of episodes whose index is below ``random_below``, else with ``policy``.

    The paper's first ``learning_starts`` episodes are uniformly random; with several envs
    playing different episodes at once, the episode index in the tensordict says which is which.
    """

    def __init__(self, policy, random, random_below: int, action_spec, action_key="action"):
        super().__init__()
        self.policy, self.random, self.random_below = policy, random, int(random_below)
        self.in_keys, self.out_keys = ["episode_index"], [action_key]
        self.action_key = action_key
        # A spec for every output: the collector then needs no trial call of the policy (which
        # would draw random numbers before the first decision).
        self.spec = Composite({action_key: action_spec.clone()}, shape=action_spec.shape)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        rand = td.get("episode_index").reshape(-1) < self.random_below
        if bool(rand.all()):
            return self.random(td)
        if not bool(rand.any()):
            return self.policy(td)
        r = self.random(td.copy()).get(self.action_key)
        td = self.policy(td)
        a = td.get(self.action_key)
        pick = rand.reshape(*a.shape[: td.ndim], *([1] * (a.ndim - td.ndim)))
        td.set(self.action_key, torch.where(pick, r, a))
        return td


#: Per-decision booleans a transform may write (``(DIAGNOSTICS_KEY, name)``, at the state a decision
#: is taken in); each finished episode lists them per decision under ``"diagnostics"``. The
#: collector knows no names: e.g. SARL's ``oracle_in_candidates`` (transforms/prompt_space.py).
DIAGNOSTICS_KEY = "diagnostics"


@dataclass
class _Running:
    """One env slot's episode in progress."""

    index: int
    decisions: int = 0
    base_steps: int = 0
    prompts: list[str] = field(default_factory=list)
    diagnostics: dict[str, list[bool]] = field(default_factory=dict)
    stages: dict[str, bool] = field(default_factory=dict)  # reached at some decision end


class EpisodeCollector:
    """Finished episodes (and every decision) of ``env`` under ``policy`` (see the module docstring).

    Args:
        env: a TorchRL env whose base env(s) are ManiSkillEnv (``schedule_episodes``).
        policy: a TensorDict module writing ``"action"``.
        base_seed: episode ``e`` is reset with seed ``base_seed + e``.
        next_index: per env slot, the episode it plays next (``None``: slot ``g`` starts at ``g``).
        exploration: the collector's exploration type (random, or deterministic for greedy evaluation).
    """

    def __init__(
        self,
        env: EnvBase,
        policy,
        *,
        base_seed: int,
        next_index: list[int] | None = None,
        exploration: ExplorationType = ExplorationType.RANDOM,
    ):
        self.env = env
        self.slots = max(1, int(env.batch_size.numel()))  # slot g plays episodes g, g + slots, ...
        nxt = list(range(self.slots)) if next_index is None else [int(i) for i in next_index]
        if len(nxt) != self.slots:
            raise ValueError(f"next_index has {len(nxt)} entries for {self.slots} env slots")
        _started(env).schedule_episodes(int(base_seed), nxt, self.slots)  # a ParallelEnv sends it to every worker
        self.running = [_Running(i) for i in nxt]
        self.collector = Collector(
            env,
            policy,
            frames_per_batch=self.slots,
            total_frames=-1,
            exploration_type=exploration,
            use_buffers=False,
            trust_policy=True,
            track_traj_ids=False,
            auto_register_policy_transforms=False,
        )
        self._it: Iterator | None = None

    def next_index(self) -> list[int]:
        """Per slot, the episode it is playing (or about to start): where a resumed run restarts."""
        return [r.index for r in self.running]

    def step(self) -> tuple[TensorDictBase, list[dict]]:
        """One decision of every env: the batch (``[slots]``, holding ``"next"``) and the episodes it finished."""
        if self._it is None:
            self._it = iter(self.collector)
        batch = next(self._it).reshape(-1)
        finished = []
        for g in range(self.slots):
            row, run = batch[g], self.running[g]
            index = int(row.get("episode_index"))
            if index != run.index:
                raise RuntimeError(f"env slot {g} plays episode {index}, its schedule says {run.index}")
            nxt = row.get("next")
            run.decisions += 1
            # A decision's base steps and prompt come from a VLATransform; a base env's step is one step.
            run.base_steps += int(nxt.get("base_steps")) if "base_steps" in nxt.keys() else 1
            if "prompt" in nxt.keys():
                run.prompts.append(_one_string(nxt.get("prompt")))
            if DIAGNOSTICS_KEY in row.keys():
                for k, v in row.get(DIAGNOSTICS_KEY).items():
                    run.diagnostics.setdefault(k, []).append(bool(v.all()))
            if "stages" in nxt.keys():
                for k, v in nxt.get("stages").items():
                    run.stages[k] = run.stages.get(k, False) or bool(v.any())
            if bool(nxt.get("done").all()):
                shown = run.prompts if len(set(run.prompts)) > 1 else run.prompts[:1]
                finished.append(
                    {
                        "slot": g,
                        "episode_index": run.index,
                        "success": bool(nxt.get("success").all()),
                        "return": float(nxt.get("episode_reward").sum()),
                        "decisions": run.decisions,
                        "base_steps": run.base_steps,
                        "prompts": " | ".join(shown),
                        "diagnostics": run.diagnostics,
                        "stages": run.stages,
                    }
                )
                self.running[g] = _Running(run.index + self.slots)
        return batch, finished

    def shutdown(self) -> None:
        """Stop the collector; the env stays open (its owner closes it)."""
        self.collector.shutdown(close_env=False)


def _one_string(value) -> str:
    """A string entry of one env's tensordict (``NonTensorData`` or ``str``)."""
    return prompts_from(value, 1)[0]


def _started(env: EnvBase) -> EnvBase:
    """``env``, with its worker processes started (a ``ParallelEnv`` dispatches method calls only then)."""
    inner = env
    while not isinstance(inner, ParallelEnv) and hasattr(inner, "base_env"):
        inner = inner.base_env
    if isinstance(inner, ParallelEnv) and inner.is_closed:
        inner.start()
    return env
