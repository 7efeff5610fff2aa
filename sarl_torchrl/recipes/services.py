"""The services a training script constructs and calls; none knows a method, each is handed what it needs.

:class:`Progress` (where a run is: a checkpoint's ``progress``), :class:`Checkpointer` (one atomic
file with the replay buffer), :class:`Evaluator` (evaluation in isolation: its own env stack and
random streams, seeded from ``(EVAL_SEED_BASE, seed, episode)`` for each pass and put back after,
so evaluation leaves training bit for bit as it is: ``tests/test_eval_isolation.py``),
:class:`Video`, :class:`RunRecord` (logs, progress bar, the run's files), :class:`Stopper` (a stop
request served at a safe point), and the schedule's arithmetic.
"""

from __future__ import annotations

import copy
import dataclasses
import random
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType
from tqdm import tqdm

from ..data.replay import buffer_state, load_buffer_state
from ..episodes import EpisodeCollector
from ..utils.failpoints import failpoint
from ..utils.lifecycle import RunInterrupted, StopRequest
from ..utils.outputs import caption, write_csv, write_summary, write_video
from ..utils.rng import capture_rng, restore_rng
from ..utils.run_dir import RunDirError, load_state, save_state
from ..utils.run_logging import RunLogger, plot_curve
from .parts import EVAL_SEED_BASE, first_layout, num_workers


class EvaluationAbandoned(Exception):
    """A stop was requested during an evaluation: the pass is dropped and made again at resume."""


@dataclass
class Progress:
    """Where a run is (checkpointed; :meth:`load` updates in place, so holders of the lists keep them)."""

    episode: int = 0
    demos_done: bool = False
    offline_done: bool = False
    offline_steps: int = 0  # of the offline phase, so that a stop inside it resumes where it was
    grad_steps: int = 0
    env_steps: int = 0
    vlm_calls_in_updates: int = 0
    next_index: list[int] | None = None  # per env slot, the episode it plays next
    episode_rows: list[dict] = field(default_factory=list)
    eval_rows: list[dict] = field(default_factory=list)
    evals: list[dict] = field(default_factory=list)
    wall: float = 0.0  # wall time of the processes before this one
    started: float = field(default_factory=time.perf_counter, repr=False)

    def wall_time(self) -> float:
        return self.wall + (time.perf_counter() - self.started)

    def state(self) -> dict:
        out = dataclasses.asdict(self)
        del out["started"]
        out["wall"] = self.wall_time()
        return out

    def load(self, state: dict) -> None:
        for f in dataclasses.fields(self):
            if f.name in state:  # checkpoints older than stop requests have no offline_steps
                value = state[f.name]
                if isinstance(value, list) and isinstance(getattr(self, f.name), list):
                    getattr(self, f.name)[:] = value
                else:
                    setattr(self, f.name, value)


class Checkpointer:
    """``out/checkpoint/state.pt``: the script's state (learner, RNGs, progress) plus the replay buffer."""

    def __init__(self, out: Path):
        self.path = Path(out) / "checkpoint" / "state.pt"

    def save(self, state: dict, rb) -> None:
        save_state(self.path, {**state, "buffer": buffer_state(rb), "buffer_len": len(rb)})  # failpoint "checkpoint_write"

    def load(self, rb) -> dict:
        """The saved state, with ``rb`` refilled from it."""
        state = load_state(self.path)
        if state["buffer_len"]:
            load_buffer_state(rb, state["buffer"])
        if len(rb) != state["buffer_len"]:
            raise RunDirError(f"checkpoint {self.path}: buffer has {len(rb)} transitions, expected {state['buffer_len']}")
        episode = (state.get("progress") or {}).get("episode")
        print(f"resuming from {self.path} (after training episode {episode}, {len(rb)} transitions)", file=sys.stderr, flush=True)
        return state


class Video:
    """Frames recorded while :attr:`on`, captioned with the episode and the prompt the VLA was sent."""

    def __init__(self, label: Callable[[list[str]], str] = lambda prompts: f"prompt: {prompts[0]}"):
        self.frames: list[np.ndarray] = []
        self.on, self.title, self.label = False, "", label

    def grabber(self, base):
        """The ``on_base_step`` callback of a VLA transform over ``base``."""

        def grab(prompts, _next):
            if self.on:
                self.frames.append(caption(base.render_frame().cpu().numpy(), f"{self.title}  {self.label(prompts)}"))

        return grab


class Evaluator:
    """Evaluation passes in isolation (see the module docstring). ``make_env`` builds the evaluation
    env stack, once, inside the first isolated region (building it may draw random numbers); ``vla``'s
    generator is isolated too; each pass's ``evals.csv`` rows go to ``rows``; a ``stop`` request abandons
    a pass; ``video`` films the first ``video.episodes`` episodes of a recorded one."""

    def __init__(self, cfg: DictConfig, make_env: Callable[[], EnvBase], vla, rows: list, *, stop=None, video=None):
        self.cfg, self.make_env, self.vla, self.rows = cfg, make_env, vla, rows
        self.stop: StopRequest | None = stop
        self.video = video
        self.env: EnvBase | None = None
        self.workers = num_workers(cfg, evaluation=True)

    @contextmanager
    def isolated(self, episode: int):
        """The evaluation env stack, under random streams seeded from ``(EVAL_SEED_BASE, seed, episode)``."""
        saved = capture_rng(self.vla)
        try:
            if self.env is None:
                self.env = self.make_env()
            seed = int(np.random.SeedSequence([EVAL_SEED_BASE, int(self.cfg.seed), int(episode)]).generate_state(1)[0])
            torch.manual_seed(seed)
            np.random.seed(seed)
            random.seed(seed)
            if saved["vla"] is not None:
                self.vla.set_rng_state(torch.Generator().manual_seed(seed).get_state())
            yield self.env
        finally:
            restore_rng(saved, self.vla)

    def episodes(
        self, env: EnvBase, policy, *, greedy: bool, record: bool = False, title: str = "eval ep", desc=None
    ) -> list[dict]:
        """The finished records (:class:`~sarl_torchrl.episodes.EpisodeCollector`'s) of episodes
        ``0..eval.num_evaluations-1`` of the fixed layouts under ``policy``; the first ``video.episodes``
        are filmed if ``record`` (one worker), ``desc`` shows a progress bar. With several workers, a worker
        may start an episode past the last before the others end; those are dropped."""
        n = int(self.cfg.eval.num_evaluations)
        base_seed = EVAL_SEED_BASE + first_layout(self.cfg)  # eval.first_layout=K: new layouts
        exploration = ExplorationType.DETERMINISTIC if greedy else ExplorationType.RANDOM
        stream = EpisodeCollector(env, policy, base_seed=base_seed, exploration=exploration)
        results: dict[int, dict] = {}
        videos = int(self.cfg.video.episodes) if record and self.video is not None and self.workers == 1 else 0
        bar = None if desc is None else tqdm(total=n, desc=desc, unit="ep")
        try:
            while len(results) < n:
                failpoint("evaluation")
                if self.stop is not None and self.stop.requested:
                    raise EvaluationAbandoned
                i = stream.running[0].index
                if self.video is not None:
                    self.video.on, self.video.title = i < videos, f"{title} {i}"
                with torch.no_grad():
                    _, finished = stream.step()
                done = {f["episode_index"]: f for f in finished if f["episode_index"] < n}
                results.update(done)
                if bar is not None:
                    bar.update(len(done))
        finally:
            stream.shutdown()
            if bar is not None:
                bar.close()
            if self.video is not None:
                self.video.on = False
        return [results[i] for i in range(n)]

    def play(self, env: EnvBase, policy, *, greedy: bool, label: str, after_episode: int, record: bool = False) -> float:
        """:meth:`episodes`, their rows appended to ``rows`` (``pass`` = ``label``: ``primary``, ``greedy``,
        ``vlm_free``); returns the success rate."""
        results = self.episodes(env, policy, greedy=greedy, record=record)
        keep = ("success", "decisions", "prompts")
        for i, r in enumerate(results):
            self.rows.append(
                {"after_episode": after_episode, "eval_episode": i, **{k: r[k] for k in keep}, "greedy": greedy, "pass": label}
            )
        return float(np.mean([r["success"] for r in results]))

    def close(self) -> None:
        if self.env is not None:
            self.env.close()


def evaluation_passes(cfg: DictConfig, vlm_free: bool = False) -> list[tuple[str, bool]]:
    """``(label, greedy)`` of each pass an evaluation makes: the primary one (``eval.deterministic``), then the
    same layouts acted greedily (``eval.greedy_also``), then VLM-free (SARL's ``eval.vlm_free``)."""
    det = bool(cfg.eval.deterministic)
    passes = [("primary", det)]
    if bool(cfg.eval.get("greedy_also", False)) and not det:
        passes.append(("greedy", True))
    if vlm_free:
        passes.append(("vlm_free", det))
    return passes


class RunRecord:
    """A training run's logs and outputs (see the module docstring)."""

    def __init__(self, cfg: DictConfig, method: str, progress: Progress, run_id: str, resumed: bool):
        self.cfg, self.method, self.progress, self.out = cfg, method, progress, Path(cfg.out)
        self.logger = RunLogger(
            self.out,
            bool(cfg.logger.wandb),
            str(cfg.logger.project),
            f"{method}-{cfg.task}-s{int(cfg.seed)}",
            OmegaConf.to_container(cfg, resolve=True),
            run_id=run_id,
            last_step=progress.episode if resumed else None,
        )
        n = int(cfg.train.num_episodes)
        self.bar = tqdm(total=n, initial=progress.episode, desc=f"{method} {cfg.task}", unit="ep")

    def episode(self, row: dict) -> None:
        """A finished training episode's row: kept and logged."""
        self.progress.episode_rows.append(row)
        scalars = {k: v for k, v in row.items() if isinstance(v, (int, float, bool)) and v is not None}
        self.logger.log(scalars, step=row["episode"])

    def show(self, **extra) -> None:
        """The progress bar, after the episode's row and its evaluation (if one was due)."""
        rows, evals = self.progress.episode_rows, self.progress.evals
        self.bar.update(1)
        self.bar.set_postfix(success=rows[-1]["success"], eval=None if not evals else evals[-1]["success_rate"], **extra)

    def evaluation(self, entry: dict) -> None:
        self.progress.evals.append(entry)
        self.logger.log({"eval/success_rate": entry["success_rate"]}, step=entry["episode"])

    def write_episodes(self) -> None:
        write_csv(self.out / "episodes.csv", self.progress.episode_rows)  # readable while it runs

    def close(self) -> None:
        self.bar.close()
        self.logger.close()

    def finish(self, task, extras: dict, *, transitions: int, frames: list, resumed: bool) -> dict:
        """Write the run's outputs; ``extras``: the method's own summary keys."""
        cfg, p, out = self.cfg, self.progress, self.out
        self.write_episodes()
        if p.eval_rows:
            write_csv(out / "evals.csv", p.eval_rows)
        if frames:
            write_video(out / "video.mp4", frames, fps=int(cfg.video.fps))
        title = f"{self.method} on {cfg.task}"
        plot_curve(out / "curve.png", p.evals, p.episode_rows, title, int(cfg.train.learning_starts))
        last = [r["success"] for r in p.episode_rows[-25:]]
        summary = {
            "command": "train",
            "task": cfg.task,
            "method": self.method,
            "seed": int(cfg.seed),
            "episodes": p.episode,
            "evals": p.evals,
            "final_success_rate": p.evals[-1]["success_rate"] if p.evals else None,
            "vla": cfg.vla.name,
            "vla_checkpoint": task.vla.checkpoint_digest,
            "obs": cfg.outer_policy.obs,
            "train_success_rate_last_25": float(np.mean(last)) if last else None,
            **extras,
            "transitions": transitions,
            "grad_steps": p.grad_steps,
            "env_steps": p.env_steps,
            "high_level_step": task.high_level_step,
            "horizon": task.horizon,
            "decision_horizon": task.decision_horizon,
            "gamma": task.gamma,
            "reward_mode": cfg.env.reward_mode,
            "wall_time_s": p.wall_time(),
            "resumed": resumed,
            "config": OmegaConf.to_container(cfg, resolve=True),
        }
        write_summary(out, summary)
        return summary


#: Offline gradient steps between two looks at a stop request.
STOP_CHECK_STEPS = 50


def offline_blocks(cfg: DictConfig, progress: Progress, transitions: int):
    """The offline phase when learning starts, ``train.offline_multi_grad_step`` steps per transition so
    far, as block sizes (a stop request between blocks resumes at the step it was; ``progress.offline_steps``)."""
    total = int(cfg.train.offline_multi_grad_step) * transitions
    while progress.offline_steps < total:
        k = min(STOP_CHECK_STEPS, total - progress.offline_steps)
        yield k
        progress.offline_steps += k


def gradient_steps(learner, rb, n: int, progress: Progress, vlm=None) -> dict:
    """``n`` gradient steps of ``learner`` on batches of ``rb``; counts any VLM call made meanwhile
    (there must be none: the buffer holds next-state masks). Returns the last step's scalar losses."""
    calls = vlm.num_calls if vlm is not None else 0
    stats = None
    for _ in range(n):
        failpoint("grad_step")
        stats = learner.learn(rb.sample())
        progress.grad_steps += 1
    if vlm is not None:
        progress.vlm_calls_in_updates += vlm.num_calls - calls
    return {} if stats is None else {k: float(v.detach()) for k, v in stats.items() if v.numel() == 1}


def store_decisions(batch, rb, progress: Progress, starts: int, to_stored: Callable) -> int:
    """Each env's decision of ``batch`` into ``rb`` (``to_stored(td, mode)``: what the buffer keeps of it), its
    base steps counted; returns how many were on-policy (episodes from ``starts`` on: the rest are random)."""
    on_policy = 0
    for td in (batch[g] for g in range(batch.shape[0])):
        mode = "random" if int(td.get("episode_index")) < starts else "policy"
        rb.extend(to_stored(td, mode).unsqueeze(0))
        progress.env_steps += int(td.get(("next", "base_steps")))
        on_policy += mode == "policy"
    return on_policy


def episode_row(progress: Progress, finished: dict, starts: int, buffer: int, before: dict, after: dict) -> dict:
    """Count a finished training episode; its ``episodes.csv`` row (``before``/``after``: the method's columns)."""
    progress.episode += 1
    keep = ("success", "return", "decisions", "base_steps", "prompts")
    return {
        "episode": progress.episode,
        "mode": "random" if finished["episode_index"] < starts else "policy",
        "buffer": buffer,
        "grad_steps": progress.grad_steps,
        "env_steps": progress.env_steps,
        **before,
        "episode_index": finished["episode_index"],
        **{k: finished[k] for k in keep},
        **after,
    }


def evaluation_due(cfg: DictConfig, progress: Progress) -> bool:
    """An evaluation is due after every ``eval.eval_every``-th episode and the last, unless it was made."""
    e, n = progress.episode, int(cfg.train.num_episodes)
    due = e > 0 and (e % int(cfg.eval.eval_every) == 0 or e == n)
    return due and (not progress.evals or progress.evals[-1]["episode"] != e)


class Stopper:
    """Serves a stop request (SIGINT/SIGTERM) at a safe point: a checkpoint of the state there, ``episodes.csv``,
    and :class:`~sarl_torchrl.utils.lifecycle.RunInterrupted` (exit 130; ``resume=true`` continues)."""

    def __init__(self, request: StopRequest, checkpointer: Checkpointer, rb, record: "RunRecord", num_episodes: int):
        self.request, self.checkpointer, self.rb, self.record, self.n = request, checkpointer, rb, record, num_episodes

    def check(self, state: Callable[[], dict]) -> None:
        """Stop here if a stop was requested (``state()``: the checkpoint of this point)."""
        if self.request.requested:
            self.stop(state())

    def stop(self, state: dict):
        self.checkpointer.save(state, self.rb)
        self.record.write_episodes()
        p = self.record.progress
        raise RunInterrupted(
            f"stopped on {self.request.signal_name} after {p.episode} of {self.n} episodes; "
            f"checkpoint {self.checkpointer.path}; the same command with resume=true continues"
        )

    @contextmanager
    def abandonable(self, before: dict, video: Video | None = None):
        """An evaluation: a stop requested before it stops at once; one during it drops the pass and
        stops with ``before`` (the state taken before it, made again at resume)."""
        if self.request.requested:
            self.stop(before)
        before, frames = copy.deepcopy(before), 0 if video is None else len(video.frames)
        try:
            yield
        except EvaluationAbandoned:
            if video is not None:
                del video.frames[frames:]
            self.stop(before)
