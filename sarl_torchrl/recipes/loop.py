"""The training loop every learning method shares: schedule, evaluation, checkpoints, outputs.

SARL (:mod:`~sarl_torchrl.recipes.sarl`) and the action-space baselines DSRL and Residual RL
(:mod:`~sarl_torchrl.recipes.steering`) differ in their outer action, learner and stored
transition; the paper runs them under one schedule (Tables "SARL/DSRL/Residual RL
hyperparameters"), which lives here once:

- ``train.human_demos`` demo episodes (where a method can ingest them), then
  ``train.learning_starts`` episodes of uniformly random outer actions;
- when they are done, ``train.offline_multi_grad_step`` gradient steps per transition so far;
  from then on ``train.multi_grad_step`` gradient steps after every new transition;
- every ``eval.eval_every`` training episodes, ``eval.num_evaluations`` episodes on a fixed set of
  layouts (seeds ``EVAL_SEED_BASE + i``, the same for every method, so curves compare);
  evaluation never changes training (see "Evaluation in isolation" below);
- every ``train.checkpoint_every`` episodes a crash-safe checkpoint (learner, optimizers, buffer,
  method state, RNGs, progress); ``resume=true`` continues from it;
- on SIGINT (Ctrl-C) or SIGTERM the run stops at the next safe point, writes a checkpoint there
  and exits (:class:`~sarl_torchrl.utils.lifecycle.RunInterrupted`, exit 130): the end of the episode
  being played (with one env, so that ``resume=true`` then equals an uninterrupted run), within the
  offline update phase, or at once during an evaluation, which is abandoned and made again at resume.

A TorchRL collector drives every decision (:mod:`~sarl_torchrl.episodes`): ``env.num_workers`` env worker
processes (or the one stack in this process), one decision of each env per batch, the envs
playing the scheduled episodes ``seed * TRAIN_SEED_STRIDE + e``; the loop stores each batch,
takes ``multi_grad_step`` gradient steps per new on-policy transition, and counts finished
episodes for the schedule above. With one worker this is exactly the paper's
decision-by-decision order. With several, an episode's randomness is the schedule's (its
layout and the VLA's sampling) but the policy that acts in it is whatever the learner is at
that decision; a resume restarts the episodes in progress at the checkpoint (the decisions they
had taken stay in the buffer; with one worker a checkpoint falls between episodes, so nothing
is restarted and a resumed run equals an uninterrupted one).

Evaluation in isolation: evaluation episodes run in their own env stack (their own ManiSkill
sim, transforms and, for SARL, a copy of the prompt cache with a fork of the VLM and fresh refresh
clocks), and under their own random streams (torch, numpy, Python and the VLA's generator are
seeded from ``(seed, episode)`` for the evaluation and put back afterwards). So ``eval.eval_every``,
``eval.num_evaluations`` and ``eval.greedy_also`` leave every training row, the replay buffer and
the learner bit-for-bit as they are (``tests/test_eval_isolation.py``). The one deliberate
exception is ``eval.grow_cache=true``: the sampled evaluation's new prompts then join the
training cache (as in the paper's code, where one cache serves both).

Outputs under ``out``: ``summary.json`` (docs/architecture.md, "Run outputs"; + wall time, environment steps),
``episodes.csv``, ``evals.csv``, ``curve.png``, ``video.mp4`` (final evaluation), TorchRL CSV logs
and wandb's offline run.
"""

from __future__ import annotations

import copy
import functools
import random
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.utils import ExplorationType
from tqdm import tqdm

from ..configs.checks import validate
from ..data.replay import buffer_state, load_buffer_state
from ..envs.maniskill import ManiSkillEnv
from ..episodes import EpisodeCollector, ModePolicy, make_workers
from ..factories import check_parts, high_level_step, import_user_modules, make_vla, vla_cameras
from ..utils.failpoints import failpoint
from ..utils.lifecycle import RunInterrupted, StopRequest
from ..utils.outputs import caption, write_csv, write_summary, write_video
from ..utils.rng import capture_rng, restore_rng
from ..utils.run_dir import RunDirError, load_state, save_state
from ..utils.run_logging import RunLogger, plot_curve

TRAIN_SEED_STRIDE = 100_003
EVAL_SEED_BASE = 7_000_000
DEMO_SEED_BASE = 9_000_000
#: Offline gradient steps between two looks at a stop request.
STOP_CHECK_STEPS = 50


class EvaluationAbandoned(Exception):
    """A stop was requested during an evaluation: the pass is dropped and made again at resume."""


def make_base_env(cfg: DictConfig, worker: int = 0, image_size: int | None = None, vla=None) -> ManiSkillEnv:
    """The run's ManiSkillEnv (a stage-progress reward is computed on top of the sparse one):
    ``env.num_envs`` sims in one process (ManiSkill's GPU sim batches them), as worker ``worker``,
    its camera at ``image_size`` (default: the Q-function's ``outer_policy.image_resolution``),
    with the cameras ``vla`` reads."""
    reward = "sparse" if cfg.env.reward_mode == "stage_progress" else cfg.env.reward_mode
    n = int(cfg.env.get("num_envs", 1))
    size = int(cfg.outer_policy.image_resolution[0]) if image_size is None else int(image_size)
    # device="cpu": the tensordicts live where the learner and the VLA do (a GPU sim's tensors are moved).
    return ManiSkillEnv(
        cfg.task,
        num_envs=n,
        sim_backend=cfg.env.sim_backend,
        reward_mode=reward,
        image_size=size,
        slot_offset=worker * n,
        device="cpu",
        camera_sizes=None if vla is None else vla_cameras(vla),
    )


def build_worker(run_cls: type, cfg: DictConfig, evaluation: bool, worker: int):
    """Env worker ``worker``'s stack, in its own process: its ManiSkillEnv, its VLA, ``run_cls``'s worker transforms."""
    torch.set_num_threads(int(cfg.threads))
    import_user_modules(cfg)  # a spawned worker: the user's tasks register here too
    vla = make_vla(cfg, int(cfg.seed))
    base = make_base_env(cfg, worker=worker, image_size=run_cls.camera_size(cfg), vla=vla)
    return TransformedEnv(base, Compose(*run_cls.worker_transforms(cfg, base, vla, evaluation)))


class OuterLoopRun:
    """One training run. Subclasses build ``self.env`` and the learner and implement the hooks."""

    method = "?"

    def __init__(self, cfg: DictConfig):
        self.cfg = cfg
        self.out = Path(cfg.out)
        self.task, self.seed = cfg.task, int(cfg.seed)
        torch.manual_seed(self.seed)
        random.seed(self.seed)
        np.random.seed(self.seed)
        torch.set_num_threads(int(cfg.threads))
        import_user_modules(cfg)  # env.imports: the user's task modules
        validate(cfg, "train")  # the CLI's checks, also for runs built in Python (ConfigError is a ValueError)
        self.pixels = cfg.outer_policy.obs == "pixels"
        self.progress_reward = cfg.env.reward_mode == "stage_progress"
        self.num_workers = int(cfg.env.get("num_workers", 1))
        # Evaluation is isolated (its own stacks and random streams), so it may run on more workers than training.
        ew = cfg.eval.get("num_workers", None)
        self.eval_workers = self.num_workers if ew is None else int(ew)
        # With one worker, this is the env the run steps; with several, it only describes the
        # task (specs, instruction, stages, horizon) and each worker process makes its own.
        self.vla = make_vla(cfg, self.seed)
        self.base = make_base_env(cfg, image_size=self.camera_size(cfg), vla=self.vla)
        self._eval_env = None  # built at the first evaluation (see make_env)
        self.horizon = int(self.base.max_episode_steps)
        self.hls = high_level_step(cfg, self.task)
        # H in the high-level MDP's own steps (decisions): paper Table "MDP Definition".
        self.decision_horizon = -(-self.horizon // self.hls)
        sac = cfg.sac
        self.gamma = float(sac.discount) if sac.discount is not None else 1.0 - 1.0 / self.decision_horizon
        check_parts(self.vla, self.base)
        self.frames: list[np.ndarray] = []
        self.recording: dict = {"on": False, "label": ""}
        self.vlm = None
        # Progress (checkpointed).
        self.episode = 0
        self.demos_done = False
        self.offline_done = False
        self.offline_steps = 0  # of the offline phase, so that a stop inside it resumes where it was
        self.grad_steps = 0
        self.env_steps = 0
        self.vlm_calls_in_updates = 0
        self.episode_rows: list[dict] = []
        self.eval_rows: list[dict] = []
        self.evals: list[dict] = []
        self.wall_before = 0.0
        self.next_index: list[int] | None = None  # per env slot, the episode it plays next
        self._stop: StopRequest | None = None  # set while train() runs

    def network_kwargs(self) -> dict:
        """The encoder/MLP settings every learner's networks take (paper keys ``sac.*``, ``outer_policy.*``)."""
        op, sac = self.cfg.outer_policy, self.cfg.sac
        n_obj = None if self.pixels else self.base.observation_spec["observation", "objects"].shape[-2]
        return dict(
            obs=op.obs,
            num_objects=n_obj,
            image_size=int(op.image_resolution[0]),
            hidden_dims=list(sac.hidden_dims),
            cnn_features=list(sac.cnn_features),
            cnn_strides=list(sac.cnn_strides),
            cnn_padding=str(sac.cnn_padding),
            cnn_latent_dim=int(sac.cnn_latent_dim),
            state_dim=int(op.state_dim),
            layer_norm=bool(sac.layer_norm),
            dropout=float(sac.dropout_rate),
            state_features=str(op.state_features),
        )

    def make_env(self, evaluation: bool):
        """The method's env stack: training's (``self.env``) or evaluation's own.

        ``env.num_workers`` (evaluation: ``eval.num_workers``) stacks of :meth:`worker_transforms` over their own ManiSkillEnv (in
        this process for one worker, else a ``ParallelEnv`` of processes), under
        :meth:`outer_transforms` in this process. Each call builds new transforms, so training's
        and evaluation's stacks share no per-env state; the learner's modules (actor, Q-function)
        are shared, read-only in evaluation.
        """
        outer = self.outer_transforms(evaluation)
        n = self.eval_workers if evaluation else self.num_workers
        if n == 1:
            base = self.base if not evaluation else make_base_env(self.cfg, image_size=self.camera_size(self.cfg), vla=self.vla)
            inner = self.worker_transforms(self.cfg, base, self.vla, evaluation, self.grabber(base))
            return TransformedEnv(base, Compose(*inner, *outer))
        workers = make_workers(functools.partial(build_worker, type(self), self.cfg, evaluation), n)
        return TransformedEnv(workers, Compose(*outer)) if outer else workers

    # ------------------------------------------------------------------ hooks
    @staticmethod
    def camera_size(cfg: DictConfig) -> int:
        """The scene camera's image side: the Q-function's pixels (SARL may render for its VLM instead)."""
        return int(cfg.outer_policy.image_resolution[0])

    @staticmethod
    def worker_transforms(cfg: DictConfig, base: ManiSkillEnv, vla, evaluation: bool, on_base_step=None) -> list:
        """The transforms each env worker runs over its ManiSkillEnv (the VLA's, rewards, counters).

        A static method of plain arguments: worker processes build their stack from it.
        """
        raise NotImplementedError

    def outer_transforms(self, evaluation: bool) -> list:
        """The transforms of this process, over all workers (SARL's prompt space)."""
        return []

    def acting_policy(self):
        """The TensorDict module that acts on-policy (and, under greedy exploration, in evaluation)."""
        raise NotImplementedError

    def random_policy(self):
        """The TensorDict module of the first ``learning_starts`` episodes."""
        raise NotImplementedError

    def begin_evaluation(self) -> None:
        """Called before each evaluation pass: give the evaluation stack its copies of acting state."""

    def end_evaluation(self, primary: bool) -> None:
        """Called after each evaluation pass (``primary``: the pass ``success_rate`` reports)."""

    def learn(self, batch: TensorDictBase) -> dict:
        """One gradient step on ``batch``; returns its losses (tensors)."""
        raise NotImplementedError

    def store(self, td: TensorDictBase, mode: str) -> None:
        """Add the decision ``td`` (holding ``"next"``) to the replay buffer."""
        raise NotImplementedError

    def episode_extras(self, finished: dict) -> dict:
        """Extra columns of a finished training episode's row (``finished``: the collector's record)."""
        return {}

    def learner_state(self) -> dict:
        raise NotImplementedError

    def load_learner_state(self, state: dict) -> None:
        raise NotImplementedError

    def summary_extras(self) -> dict:
        return {}

    def ingest_demos(self, n: int) -> None:
        raise ValueError(f"method={self.method} cannot ingest train.human_demos")

    # ------------------------------------------------------------------ helpers
    def grabber(self, base: ManiSkillEnv):
        """The ``on_base_step`` callback that records ``base``'s frames while a video is on
        (one worker only: worker processes do not record)."""

        def grab(prompts, _next):
            if self.recording["on"]:
                frame = base.render_frame().cpu().numpy()
                self.frames.append(caption(frame, f"{self.recording['label']}  {self.frame_label(prompts)}"))

        return grab

    def frame_label(self, prompts) -> str:
        return f"prompt: {prompts[0]}"

    def update(self, n: int) -> dict:
        """``n`` gradient steps; counts any VLM call made meanwhile (there must be none)."""
        calls = self.vlm.num_calls if self.vlm is not None else 0
        stats = None
        for _ in range(n):
            failpoint("grad_step")
            stats = self.learn(self.rb.sample())
            self.grad_steps += 1
        if self.vlm is not None:
            self.vlm_calls_in_updates += self.vlm.num_calls - calls
        return {} if stats is None else {k: float(v.detach()) for k, v in stats.items() if v.numel() == 1}

    def rng_state(self) -> dict:
        """Every random stream acting consumes (a safe checkpoint: tensors and plain values)."""
        return capture_rng(self.vla)

    def set_rng_state(self, snap: dict) -> None:
        restore_rng(snap, self.vla)

    @contextmanager
    def isolated_evaluation(self, primary: bool):
        """Evaluation's own env stack and random streams; training's are put back afterwards."""
        saved = self.rng_state()
        try:
            if self._eval_env is None:
                # Inside the saved region: building it may draw random numbers (with evaluation
                # workers, TorchRL builds one worker stack here to read the specs, and its VLA
                # initialises its networks from the global generator before loading weights).
                self._eval_env = self.make_env(evaluation=True)
            seed = int(np.random.SeedSequence([EVAL_SEED_BASE, self.seed, self.episode]).generate_state(1)[0])
            torch.manual_seed(seed)
            np.random.seed(seed)
            random.seed(seed)
            if saved["vla"] is not None:
                self.vla.set_rng_state(torch.Generator().manual_seed(seed).get_state())
            self.begin_evaluation()
            try:
                yield self._eval_env
            finally:
                self.end_evaluation(primary)
        finally:
            self.set_rng_state(saved)

    def evaluate(self, record: bool) -> dict:
        n = int(self.cfg.eval.num_evaluations)
        deterministic = bool(self.cfg.eval.deterministic)
        with self.isolated_evaluation(primary=True) as env:
            rate = self._eval_pass(env, n, deterministic, record, label="primary")
        entry = {"episode": self.episode, "env_steps": self.env_steps, "success_rate": rate, "num_evaluations": n}
        if bool(self.cfg.eval.get("greedy_also", False)) and not deterministic:
            # The same layouts acted greedily, from the same starting state as the sampled pass.
            with self.isolated_evaluation(primary=False) as env:
                entry["greedy_success_rate"] = self._eval_pass(env, n, True, record=False, label="greedy")
        self.evals.append(entry)
        return entry

    def _eval_pass(self, env, n: int, greedy: bool, record: bool, label: str = "primary") -> float:
        """Episodes ``0..n-1`` of the fixed evaluation layouts; their rows go to ``evals.csv``
        (``pass`` = ``label``: ``primary``, ``greedy`` (``eval.greedy_also``), ``vlm_free``).

        With several workers, a worker may start an episode past ``n`` before the last ones end;
        those are dropped.
        """
        exploration = ExplorationType.DETERMINISTIC if greedy else ExplorationType.RANDOM
        stream = EpisodeCollector(env, self.acting_policy(), base_seed=EVAL_SEED_BASE, exploration=exploration)
        results: dict[int, dict] = {}
        videos = int(self.cfg.video.episodes) if record and self.eval_workers == 1 else 0
        try:
            while len(results) < n:
                failpoint("evaluation")
                if self._stop is not None and self._stop.requested:
                    raise EvaluationAbandoned
                i = stream.running[0].index
                self.recording.update(on=i < videos, label=f"eval ep {i}")
                with torch.no_grad():
                    _, finished = stream.step()
                results.update({f["episode_index"]: f for f in finished if f["episode_index"] < n})
        finally:
            stream.shutdown()
            self.recording["on"] = False
        for i in range(n):
            r = results[i]
            self.eval_rows.append(
                {
                    "after_episode": self.episode,
                    "eval_episode": i,
                    "success": r["success"],
                    "decisions": r["decisions"],
                    "prompts": r["prompts"],
                    "greedy": greedy,
                    "pass": label,
                }
            )
        return float(np.mean([results[i]["success"] for i in range(n)]))

    # ------------------------------------------------------------------ checkpoint
    @property
    def ckpt_dir(self) -> Path:
        return self.out / "checkpoint"

    def checkpoint_state(self) -> dict:
        """Everything a checkpoint holds but the replay buffer (which evaluation never changes)."""
        return {
            "learner": self.learner_state(),
            "rng": self.rng_state(),
            "progress": {
                "episode": self.episode,
                "demos_done": self.demos_done,
                "offline_done": self.offline_done,
                "offline_steps": self.offline_steps,
                "grad_steps": self.grad_steps,
                "env_steps": self.env_steps,
                "vlm_calls_in_updates": self.vlm_calls_in_updates,
                "next_index": self.next_index,
                "episode_rows": self.episode_rows,
                "eval_rows": self.eval_rows,
                "evals": self.evals,
                "wall": self.wall_before + (time.perf_counter() - self._t0),
            },
        }

    def save(self, state: dict | None = None) -> None:
        """One file, written atomically: learner, optimizers, buffer, acting state, RNGs, progress
        (``state``: a :meth:`checkpoint_state` taken earlier, e.g. before an abandoned evaluation)."""
        state = {
            **(self.checkpoint_state() if state is None else state),
            "buffer": buffer_state(self.rb),
            "buffer_len": len(self.rb),
        }
        save_state(self.ckpt_dir / "state.pt", state)  # failpoint "checkpoint_write" is inside

    def load(self, path: Path) -> None:
        """Continue from a checkpoint of :meth:`save` (read with ``weights_only=True``)."""
        state = load_state(path)
        self.load_learner_state(state["learner"])
        self.set_rng_state(state["rng"])
        if state["buffer_len"]:
            load_buffer_state(self.rb, state["buffer"])
        if len(self.rb) != state["buffer_len"]:
            raise RunDirError(f"checkpoint {path}: buffer has {len(self.rb)} transitions, expected {state['buffer_len']}")
        p = state["progress"]
        self.episode, self.demos_done, self.offline_done = p["episode"], p["demos_done"], p["offline_done"]
        self.offline_steps = int(p.get("offline_steps", 0))  # checkpoints older than stop requests: 0
        self.grad_steps, self.env_steps, self.vlm_calls_in_updates = p["grad_steps"], p["env_steps"], p["vlm_calls_in_updates"]
        self.episode_rows, self.eval_rows, self.evals = p["episode_rows"], p["eval_rows"], p["evals"]
        self.wall_before = p["wall"]
        # Each env slot restarts the episode it was playing (with several workers, the decisions
        # it had taken stay in the buffer; with one, checkpoints fall between episodes).
        self.next_index = p["next_index"]

    # ------------------------------------------------------------------ the loop
    def train(self, manifest: dict) -> dict:
        """The schedule; ``manifest``: the run directory's, from :func:`~sarl_torchrl.utils.run_dir.open_run`
        (the caller holds the run's lock and has checked a resume). A stop request (SIGINT/SIGTERM)
        ends it with a checkpoint and :class:`~sarl_torchrl.utils.lifecycle.RunInterrupted`."""
        with StopRequest() as self._stop:
            try:
                return self._train(manifest)
            finally:
                self._stop = None

    def _stop_here(self, state: dict | None = None) -> None:
        """Write a checkpoint of where the run is (or ``state``) and the rows so far, and stop."""
        self.save(state)
        write_csv(self.out / "episodes.csv", self.episode_rows)
        raise RunInterrupted(
            f"stopped on {self._stop.signal_name} after {self.episode} of {int(self.cfg.train.num_episodes)} "
            f"episodes; checkpoint {self.ckpt_dir / 'state.pt'}; the same command with resume=true continues"
        )

    def _evaluate_or_stop(self, record: bool) -> dict:
        """:meth:`evaluate`, or, on a stop request before or during it, a checkpoint taken before it."""
        if self._stop.requested:
            self._stop_here()
        before, frames = copy.deepcopy(self.checkpoint_state()), len(self.frames)
        try:
            return self.evaluate(record)
        except EvaluationAbandoned:
            del self.frames[frames:]
            self._stop_here(before)

    def _evaluate_if_due(self, logger: RunLogger) -> None:
        """The evaluation due after the episode just counted, unless it was already made."""
        n_eps = int(self.cfg.train.num_episodes)
        due = self.episode > 0 and (self.episode % int(self.cfg.eval.eval_every) == 0 or self.episode == n_eps)
        if due and (not self.evals or self.evals[-1]["episode"] != self.episode):
            ev = self._evaluate_or_stop(record=bool(self.cfg.video.enabled) and self.episode == n_eps)
            logger.log({"eval/success_rate": ev["success_rate"]}, step=self.episode)

    def _train(self, manifest: dict) -> dict:
        cfg, tr = self.cfg, self.cfg.train
        self._t0 = time.perf_counter()
        resumed = False
        ckpt = self.ckpt_dir / "state.pt"
        if bool(cfg.resume) and ckpt.exists():
            self.load(ckpt)
            resumed = True
        logger = RunLogger(
            self.out,
            bool(cfg.logger.wandb),
            str(cfg.logger.project),
            f"{self.method}-{self.task}-s{self.seed}",
            OmegaConf.to_container(cfg, resolve=True),
            run_id=manifest["wandb_id"],
            last_step=self.episode if resumed else None,
        )
        n_eps, starts = int(tr.num_episodes), int(tr.learning_starts)
        if not self.demos_done and int(tr.human_demos) > 0:
            self.ingest_demos(int(tr.human_demos))
        self.demos_done = True
        if cfg.eval.at_start and not self.evals:
            self._evaluate_or_stop(record=False)
        self._evaluate_if_due(logger)  # resumed after a stop that abandoned this evaluation: make it now
        bar = tqdm(total=n_eps, initial=self.episode, desc=f"{self.method} {self.task}", unit="ep")
        policy = ModePolicy(self.acting_policy(), self.random_policy(), starts, self.env.action_spec)
        stream = EpisodeCollector(self.env, policy, base_seed=self.seed * TRAIN_SEED_STRIDE, next_index=self.next_index)
        multi, stats = int(tr.multi_grad_step), {}
        try:
            while self.episode < n_eps:
                if self.episode >= starts and not self.offline_done:
                    # Learning starts: offline_multi_grad_step updates per transition so far (in
                    # blocks, so that a stop request inside this long phase resumes where it was).
                    total = int(tr.offline_multi_grad_step) * len(self.rb)
                    while self.offline_steps < total:
                        if self._stop.requested:
                            self._stop_here()
                        k = min(STOP_CHECK_STEPS, total - self.offline_steps)
                        self.update(k)
                        self.offline_steps += k
                    self.offline_done = True
                failpoint("episode")
                with torch.no_grad():
                    batch, finished = stream.step()
                on_policy = 0
                for g in range(stream.slots):
                    step = batch[g]
                    mode = "random" if int(step.get("episode_index")) < starts else "policy"
                    self.store(step, mode)
                    self.env_steps += int(step.get(("next", "base_steps")))
                    on_policy += mode == "policy"
                if self.offline_done and on_policy:
                    stats = self.update(multi * on_policy)
                self.next_index = stream.next_index()
                for f in finished:
                    if self.episode >= n_eps:
                        break  # another worker's episode, past the run's end
                    self.episode += 1
                    row = {
                        "episode": self.episode,
                        "mode": "random" if f["episode_index"] < starts else "policy",
                        "buffer": len(self.rb),
                        "grad_steps": self.grad_steps,
                        "env_steps": self.env_steps,
                        **self.row_extras(),
                        "episode_index": f["episode_index"],
                        **{k: f[k] for k in ("success", "return", "decisions", "base_steps", "prompts")},
                        **self.episode_extras(f),
                        **stats,
                    }
                    self.episode_rows.append(row)
                    logger.log(
                        {k: v for k, v in row.items() if isinstance(v, (int, float, bool)) and v is not None}, step=self.episode
                    )
                    self._evaluate_if_due(logger)
                    bar.update(1)
                    bar.set_postfix(
                        success=row["success"],
                        eval=None if not self.evals else self.evals[-1]["success_rate"],
                        **self.bar_extras(),
                    )
                    if self.episode % int(tr.checkpoint_every) == 0 or self.episode == n_eps:
                        self.save()
                        write_csv(self.out / "episodes.csv", self.episode_rows)  # readable while it runs
                # A stop request is served where a checkpoint is exact: after an episode ends (one
                # env), or after any decision with several (a resume restarts the running episodes).
                if self._stop.requested and self.episode < n_eps and (finished or stream.slots > 1):
                    self._stop_here()
        finally:
            stream.shutdown()
            bar.close()
            logger.close()
            self.env.close()
            if self._eval_env is not None:
                self._eval_env.close()
        return self._finish(resumed)

    def row_extras(self) -> dict:
        return {}

    def bar_extras(self) -> dict:
        return {}

    def _finish(self, resumed: bool) -> dict:
        out = self.out
        wall = self.wall_before + (time.perf_counter() - self._t0)
        write_csv(out / "episodes.csv", self.episode_rows)
        if self.eval_rows:
            write_csv(out / "evals.csv", self.eval_rows)
        if self.frames:
            write_video(out / "video.mp4", self.frames, fps=int(self.cfg.video.fps))
        plot_curve(
            out / "curve.png", self.evals, self.episode_rows, f"{self.method} on {self.task}", int(self.cfg.train.learning_starts)
        )
        summary = {
            "command": "train",
            "task": self.task,
            "method": self.method,
            "seed": self.seed,
            "episodes": self.episode,
            "evals": self.evals,
            "final_success_rate": self.evals[-1]["success_rate"] if self.evals else None,
            "vla": self.cfg.vla.name,
            "vla_checkpoint": self.vla.checkpoint_digest,
            "obs": self.cfg.outer_policy.obs,
            "train_success_rate_last_25": float(np.mean([r["success"] for r in self.episode_rows[-25:]]))
            if self.episode_rows
            else None,
            **self.summary_extras(),
            "transitions": len(self.rb),
            "grad_steps": self.grad_steps,
            "env_steps": self.env_steps,
            "high_level_step": self.hls,
            "horizon": self.horizon,
            "decision_horizon": self.decision_horizon,
            "gamma": self.gamma,
            "reward_mode": self.cfg.env.reward_mode,
            "wall_time_s": wall,
            "resumed": resumed,
            "config": OmegaConf.to_container(self.cfg, resolve=True),
        }
        write_summary(out, summary)
        return summary
