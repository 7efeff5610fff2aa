"""`sarl train method=sarl`: the loop of the paper's Algorithm 2 over TorchRL parts.

Pipeline: ``ManiSkillEnv -> VLATransform (prompt slot -> VLA -> base steps) ->
SemanticActionSpace (cache, candidates, mask) -> ActionMask -> StepCounter -> RewardSum``; a
:class:`~sarl_torchrl.modules.BoltzmannActor` over :class:`~sarl_torchrl.objectives.SemanticSoftQLoss`'s
online ensemble; a ``TensorDictReplayBuffer`` of decisions with next-state masks; ``SoftUpdate``.

Schedule (paper Table "SARL hyperparameters"): ``train.human_demos`` demo episodes, then
``train.learning_starts`` episodes with uniformly random candidates; when they are done,
``train.offline_multi_grad_step`` gradient steps per transition collected so far; from then on
``train.multi_grad_step`` gradient steps after every new transition. Every ``eval.eval_every``
training episodes: ``eval.num_evaluations`` episodes on a fixed set of layouts.

Outputs under ``out``: ``summary.json`` (DESIGN.md section 6 + VLM call counts, the candidate
diagnostic, wall time), ``episodes.csv``, ``evals.csv``, ``curve.png``, ``video.mp4`` (final
evaluation, chosen prompt on the frames), ``checkpoint/`` (networks, targets, optimizer, buffer,
prompt cache, RNGs; ``resume=true`` continues from it) and wandb's offline run.

The *candidate diagnostic*: at each decision, is the prompt the task's prompt-oracle sequence
would send there (envs/oracle.py, used for this log only) among the offered candidates?
"""

from __future__ import annotations

import os
import random
import shutil
import time
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.envs import ActionMask, Compose, RewardSum, StepCounter, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp
from torchrl.objectives import SoftUpdate
from tqdm import tqdm

from ..data import collect_demos, make_replay_buffer, transition
from ..envs.maniskill import ManiSkillEnv
from ..envs.oracle import PROMPT_ORACLES
from ..modules import BoltzmannActor, make_semantic_q
from ..objectives import SemanticSoftQLoss
from ..transforms.prompt_space import SemanticActionSpace
from ..transforms.stage_reward import StageProgressReward
from ..transforms.vla import VLATransform
from ..utils.outputs import caption, write_csv, write_summary, write_video
from .eval import high_level_step, make_vla

TRAIN_SEED_STRIDE = 100_003
EVAL_SEED_BASE = 7_000_000
DEMO_SEED_BASE = 9_000_000


def make_vlm(cfg: DictConfig, seed: int):
    if cfg.vlm.name == "scene":
        from ..vlm.scripted import SceneVLM

        return SceneVLM(noise=float(cfg.vlm.noise), seed=seed, primitives=bool(cfg.vlm.primitives))
    raise ValueError(f"unknown vlm {cfg.vlm.name!r}; choose scene")


class SARLRun:
    """Everything one training run holds, so that it can be checkpointed and resumed whole."""

    def __init__(self, cfg: DictConfig):
        self.cfg = cfg
        self.out = Path(cfg.out)
        self.task, self.seed = cfg.task, int(cfg.seed)
        if cfg.method != "sarl":
            raise ValueError(f"sarl train: method={cfg.method!r} is not built yet (method=sarl)")
        op, sac, tr = cfg.outer_policy, cfg.sac, cfg.train
        if int(op.action_dim) != int(op.cache_size):
            raise ValueError("outer_policy.action_dim must equal outer_policy.cache_size (one-hot over the cache)")
        if op.obs not in ("state", "pixels"):
            raise ValueError(f"outer_policy.obs must be state or pixels, got {op.obs!r}")
        if list(op.camera_names) != ["global"]:
            raise ValueError("SARL-Bench tasks have one scene camera: outer_policy.camera_names=[global]")
        if op.image_resolution[0] != op.image_resolution[1]:
            raise ValueError("outer_policy.image_resolution must be square")
        torch.manual_seed(self.seed)
        random.seed(self.seed)
        np.random.seed(self.seed)
        torch.set_num_threads(int(cfg.threads))
        self.pixels = op.obs == "pixels"
        progress = cfg.env.reward_mode == "stage_progress"
        self.base = ManiSkillEnv(self.task, sim_backend=cfg.env.sim_backend, reward_mode="sparse" if progress else cfg.env.reward_mode,
                                 image_size=int(op.image_resolution[0]))
        self.horizon = int(self.base.max_episode_steps)
        self.hls = high_level_step(cfg, self.task)
        # H in the semantic MDP's own steps (decisions); see the note in configs/train.yaml.
        self.decision_horizon = -(-self.horizon // self.hls)
        self.gamma = float(sac.discount) if sac.discount is not None else 1.0 - 1.0 / self.decision_horizon
        self.vla = make_vla(cfg, self.seed)
        self.vlm = make_vlm(cfg, self.seed)
        self.cache: list[str] = [""] * int(op.cache_size)
        self.frames: list[np.ndarray] = []
        self.recording: dict = {"on": False, "label": ""}
        self.vt = VLATransform(self.vla, self.cache, high_level_step=self.hls, policy_chunk_size=int(op.policy_chunk_size),
                               render_image=self.pixels, on_base_step=self._grab)
        self.space = SemanticActionSpace(self.vlm, self.cache, self.base.instruction, max_candidates=int(op.max_candidates),
                                         t_vlm=int(op.t_vlm))
        extra = [StageProgressReward(self.base.stage_names, float(cfg.env.stage_bonus))] if progress else []
        self.env = TransformedEnv(self.base, Compose(self.vt, *extra, self.space, ActionMask(), StepCounter(), RewardSum()))
        n_obj = self.base.observation_spec["observation", "objects"].shape[-2] if not self.pixels else None
        encoder, head = make_semantic_q(int(op.action_dim), obs=op.obs, num_objects=n_obj, image_size=int(op.image_resolution[0]),
                                        hidden_dims=list(sac.hidden_dims), cnn_features=list(sac.cnn_features),
                                        cnn_strides=list(sac.cnn_strides), cnn_padding=str(sac.cnn_padding),
                                        cnn_latent_dim=int(sac.cnn_latent_dim), state_dim=int(op.state_dim),
                                        layer_norm=bool(sac.layer_norm), dropout=float(sac.dropout_rate),
                                        state_features=str(op.state_features))
        self.loss = SemanticSoftQLoss(encoder, head, num_qs=int(sac.num_qs), softmax_temp=float(sac.softmax_temp),
                                      gamma=self.gamma, critic_reduction=str(sac.critic_reduction))
        self.updater = SoftUpdate(self.loss, tau=float(sac.tau))
        self.optim = torch.optim.Adam(self.loss.parameters(), lr=float(sac.critic_lr))
        self.actor = BoltzmannActor(self.loss.policy_values, float(sac.softmax_temp))
        self.random_actor = BoltzmannActor(self.loss.policy_values, float(sac.softmax_temp), uniform=True)
        self.rb = make_replay_buffer(int(tr.buffer_size), int(sac.batch_size), storage=str(tr.buffer_storage),
                                     scratch_dir=self.out / "buffer_memmap")
        self.oracle = PROMPT_ORACLES.get(self.task)
        # Progress (checkpointed).
        self.episode = 0
        self.demos_done = False
        self.offline_done = False
        self.grad_steps = 0
        self.vlm_calls_in_updates = 0
        self.episode_rows: list[dict] = []
        self.eval_rows: list[dict] = []
        self.evals: list[dict] = []
        self.diag = {"hits": [], "counts": []}  # per decision index
        self.wall_before = 0.0

    # ------------------------------------------------------------------ helpers
    def _grab(self, prompts, _next):
        if self.recording["on"]:
            frame = self.base.render_frame().cpu().numpy()
            self.frames.append(caption(frame, f"{self.recording['label']}  prompt: {prompts[0]}"))

    def _note_candidates(self, t: int, sequence: list[str] | None, hits: list[int]) -> None:
        if sequence is None:
            return
        want = sequence[min(t, len(sequence) - 1)]
        hit = int(want in self.space.candidates())
        hits.append(hit)
        while len(self.diag["hits"]) <= t:
            self.diag["hits"].append(0)
            self.diag["counts"].append(0)
        self.diag["hits"][t] += hit
        self.diag["counts"][t] += 1

    def update(self, n: int) -> dict:
        """``n`` gradient steps; counts any VLM call made meanwhile (there must be none)."""
        calls = self.vlm.num_calls
        stats = None
        for _ in range(n):
            batch = self.rb.sample()
            out = self.loss(batch)
            self.optim.zero_grad(set_to_none=True)
            out["loss_qvalue"].backward()
            self.optim.step()
            self.updater.step()
            self.grad_steps += 1
            stats = out
        self.vlm_calls_in_updates += self.vlm.num_calls - calls
        return {} if stats is None else {k: float(v.detach()) for k, v in stats.items()}

    def run_episode(self, seed: int, mode: str, learn: bool, label: str = "") -> dict:
        """One episode; ``mode`` random | policy | eval. Training transitions go to the buffer."""
        self.env.set_seed(seed)
        td = self.env.reset()
        actor = self.random_actor if mode == "random" else self.actor
        # The oracle sequence only feeds the training-time candidate diagnostic.
        sequence = self.oracle(self.base.unwrapped) if self.oracle is not None and mode != "eval" else None
        hits: list[int] = []
        t, prompts, stats = 0, [], {}
        exploration = ExplorationType.DETERMINISTIC if mode == "eval" and bool(self.cfg.eval.deterministic) else ExplorationType.RANDOM
        self.recording["label"] = label
        while True:
            if mode != "eval":
                self._note_candidates(t, sequence, hits)
            with set_exploration_type(exploration):
                td = actor(td)
            td = self.env.step(td)
            prompts.append(td["next", "prompt"])
            t += 1
            if mode != "eval":
                self.rb.extend(transition(td, mode).unsqueeze(0))
                if learn:
                    stats = self.update(int(self.cfg.train.multi_grad_step))
            if bool(td["next", "done"].all()):
                break
            td = step_mdp(td)
        nxt = td["next"]
        return {"success": bool(nxt["success"].all()), "return": float(nxt["episode_reward"].sum()), "decisions": t,
                "prompts": " | ".join(prompts), "oracle_in_candidates": (sum(hits) / len(hits)) if hits else None, **stats}

    def evaluate(self, record: bool) -> dict:
        n = int(self.cfg.eval.num_evaluations)
        successes = []
        for i in range(n):
            self.recording["on"] = record and i < int(self.cfg.video.episodes)
            r = self.run_episode(EVAL_SEED_BASE + i, "eval", learn=False, label=f"eval ep {i}")
            successes.append(r["success"])
            self.eval_rows.append({"after_episode": self.episode, "eval_episode": i, "success": r["success"],
                                   "decisions": r["decisions"], "prompts": r["prompts"]})
        self.recording["on"] = False
        entry = {"episode": self.episode, "success_rate": float(np.mean(successes)), "num_evaluations": n}
        self.evals.append(entry)
        return entry

    # ------------------------------------------------------------------ checkpoint
    @property
    def ckpt_dir(self) -> Path:
        return self.out / "checkpoint"

    def save(self) -> None:
        tmp = self.out / "checkpoint.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        self.rb.dumps(tmp / "buffer")
        torch.save({
            "loss": self.loss.state_dict(), "optim": self.optim.state_dict(), "space": self.space.state_dict(),
            "vla_rng": self.vla.get_rng_state(), "torch_rng": torch.get_rng_state(),
            "numpy_rng": np.random.get_state(), "python_rng": random.getstate(),
            "progress": {"episode": self.episode, "demos_done": self.demos_done, "offline_done": self.offline_done,
                         "grad_steps": self.grad_steps, "vlm_calls_in_updates": self.vlm_calls_in_updates,
                         "episode_rows": self.episode_rows, "eval_rows": self.eval_rows, "evals": self.evals,
                         "diag": self.diag, "wall": self.wall_before + (time.perf_counter() - self._t0)},
            "buffer_len": len(self.rb),
        }, tmp / "state.pt")
        # Never a moment without a whole checkpoint on disk: old -> .old, new -> in place, drop .old.
        old = self.out / "checkpoint.old"
        shutil.rmtree(old, ignore_errors=True)
        if self.ckpt_dir.exists():
            os.replace(self.ckpt_dir, old)
        os.replace(tmp, self.ckpt_dir)
        shutil.rmtree(old, ignore_errors=True)

    def _existing_checkpoint(self) -> Path | None:
        for d in (self.ckpt_dir, self.out / "checkpoint.old"):  # .old: killed between the two renames
            if (d / "state.pt").exists():
                return d
        return None

    def load(self, ckpt: Path) -> None:
        state = torch.load(ckpt / "state.pt", weights_only=False)
        self.loss.load_state_dict(state["loss"])
        self.optim.load_state_dict(state["optim"])
        self.space.load_state_dict(state["space"])
        self.vla.set_rng_state(state["vla_rng"])
        torch.set_rng_state(state["torch_rng"])
        np.random.set_state(state["numpy_rng"])
        random.setstate(state["python_rng"])
        if state["buffer_len"]:
            self.rb.loads(ckpt / "buffer")
        if len(self.rb) != state["buffer_len"]:
            raise RuntimeError(f"checkpoint buffer has {len(self.rb)} transitions, expected {state['buffer_len']}")
        p = state["progress"]
        self.episode, self.demos_done, self.offline_done = p["episode"], p["demos_done"], p["offline_done"]
        self.grad_steps, self.vlm_calls_in_updates = p["grad_steps"], p["vlm_calls_in_updates"]
        self.episode_rows, self.eval_rows, self.evals, self.diag = p["episode_rows"], p["eval_rows"], p["evals"], p["diag"]
        self.wall_before = p["wall"]

    # ------------------------------------------------------------------ the loop
    def train(self) -> dict:
        cfg, tr = self.cfg, self.cfg.train
        self._t0 = time.perf_counter()
        resumed = False
        ckpt = self._existing_checkpoint() if bool(cfg.resume) else None
        if ckpt is not None:
            self.load(ckpt)
            resumed = True
        logger = self._logger()
        n_eps, starts = int(tr.num_episodes), int(tr.learning_starts)
        if not self.demos_done and int(tr.human_demos) > 0:
            self._demos(int(tr.human_demos))
        self.demos_done = True
        if cfg.eval.at_start and not self.evals:
            self.evaluate(record=False)
        bar = tqdm(total=n_eps, initial=self.episode, desc=f"sarl {self.task}", unit="ep")
        try:
            while self.episode < n_eps:
                ep = self.episode
                if ep >= starts and not self.offline_done:
                    # Learning starts: offline_multi_grad_step updates per transition so far.
                    self.update(int(tr.offline_multi_grad_step) * len(self.rb))
                    self.offline_done = True
                mode = "random" if ep < starts else "policy"
                row = self.run_episode(self.seed * TRAIN_SEED_STRIDE + ep, mode, learn=mode == "policy")
                self.episode += 1
                row = {"episode": self.episode, "mode": mode, "cache_filled": self.space.filled, "buffer": len(self.rb),
                       "grad_steps": self.grad_steps, "vlm_calls": self.vlm.num_calls, **row}
                self.episode_rows.append(row)
                logger.log({k: v for k, v in row.items() if isinstance(v, (int, float, bool)) and v is not None}, step=self.episode)
                ev = None
                if self.episode % int(cfg.eval.eval_every) == 0 or self.episode == n_eps:
                    if not self.evals or self.evals[-1]["episode"] != self.episode:
                        ev = self.evaluate(record=bool(cfg.video.enabled) and self.episode == n_eps)
                        logger.log({"eval/success_rate": ev["success_rate"]}, step=self.episode)
                bar.update(1)
                bar.set_postfix(success=row["success"], cache=f"{self.space.filled}/{self.space.cache_size}",
                                eval=None if not self.evals else self.evals[-1]["success_rate"])
                if self.episode % int(tr.checkpoint_every) == 0 or self.episode == n_eps:
                    self.save()
                    write_csv(self.out / "episodes.csv", self.episode_rows)  # readable while it runs
        finally:
            bar.close()
            logger.close()
            self.env.close()
        return self._finish(resumed)

    def _demos(self, n: int) -> None:
        if self.oracle is None:
            raise ValueError(f"train.human_demos needs an operator prompt sequence for {self.task} (envs/oracle.py)")
        trans, ok = collect_demos(self.env, self.space, lambda i: self.oracle(self.base.unwrapped), n, lambda i: DEMO_SEED_BASE + i)
        for t in trans:
            self.rb.extend(t.unsqueeze(0))
        self.demo_successes = ok

    def _logger(self):
        return _Logger(self.out, bool(self.cfg.logger.wandb), str(self.cfg.logger.project),
                       f"sarl-{self.task}-s{self.seed}", OmegaConf.to_container(self.cfg, resolve=True))

    def _finish(self, resumed: bool) -> dict:
        out = self.out
        wall = self.wall_before + (time.perf_counter() - self._t0)
        write_csv(out / "episodes.csv", self.episode_rows)
        if self.eval_rows:
            write_csv(out / "evals.csv", self.eval_rows)
        if self.frames:
            write_video(out / "video.mp4", self.frames, fps=int(self.cfg.video.fps))
        _plot_curve(out / "curve.png", self.evals, self.episode_rows, self.task, int(self.cfg.train.learning_starts))
        by_t = [h / c if c else None for h, c in zip(self.diag["hits"], self.diag["counts"])]
        total_c = sum(self.diag["counts"])
        summary = {
            "command": "train", "task": self.task, "method": "sarl", "seed": self.seed,
            "episodes": self.episode, "evals": self.evals,
            "final_success_rate": self.evals[-1]["success_rate"] if self.evals else None,
            "vla": self.cfg.vla.name, "vlm": self.cfg.vlm.name, "obs": self.cfg.outer_policy.obs,
            "train_success_rate_last_25": float(np.mean([r["success"] for r in self.episode_rows[-25:]])) if self.episode_rows else None,
            "vlm_calls": {"total": self.vlm.num_calls, "in_td_updates": self.vlm_calls_in_updates},
            "candidate_diagnostic": {
                "oracle_prompt_in_candidates": sum(self.diag["hits"]) / total_c if total_c else None,
                "by_decision": by_t, "decisions": self.diag["counts"],
                "note": "share of training decisions whose candidate set held the prompt-oracle's prompt for that decision",
            } if self.oracle is not None else None,
            "prompt_cache": list(self.cache),
            "transitions": len(self.rb), "grad_steps": self.grad_steps,
            "high_level_step": self.hls, "horizon": self.horizon, "decision_horizon": self.decision_horizon, "gamma": self.gamma,
            "reward_mode": self.cfg.env.reward_mode,
            "wall_time_s": wall, "resumed": resumed,
            "config": OmegaConf.to_container(self.cfg, resolve=True),
        }
        if getattr(self, "demo_successes", None) is not None:
            summary["demo_successes"] = self.demo_successes
        write_summary(out, summary)
        return summary


class _Logger:
    """TorchRL's CSV logger, plus wandb (offline) when asked."""

    def __init__(self, out: Path, use_wandb: bool, project: str, name: str, config: dict):
        from torchrl.record.loggers.csv import CSVLogger

        self.loggers = [CSVLogger(exp_name=name, log_dir=str(out / "logs"))]
        if use_wandb:
            os.environ.setdefault("WANDB_MODE", "offline")
            os.environ.setdefault("WANDB_SILENT", "true")
            from torchrl.record.loggers.wandb import WandbLogger

            (out / "wandb").mkdir(parents=True, exist_ok=True)
            wl = WandbLogger(exp_name=name, offline=True, save_dir=str(out), project=project)
            wl.log_hparams(config)
            self.loggers.append(wl)

    def log(self, scalars: dict, step: int) -> None:
        for logger in self.loggers:
            for k, v in scalars.items():
                logger.log_scalar(k, float(v), step=step)

    def close(self) -> None:
        for logger in self.loggers:
            exp = getattr(logger, "experiment", None)
            if hasattr(exp, "finish"):
                exp.finish()


def _plot_curve(path: Path, evals: list[dict], rows: list[dict], task: str, starts: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6))
    if rows:
        s = np.array([r["success"] for r in rows], dtype=float)
        w = min(10, len(s))
        ma = np.convolve(s, np.ones(w) / w, mode="valid")
        ax.plot(np.arange(w, len(s) + 1), ma, color="0.6", label=f"training episodes ({w}-ep mean)")
    if evals:
        ax.plot([e["episode"] for e in evals], [e["success_rate"] for e in evals], "o-", color="C0", label="evaluation")
    ax.axvline(starts, color="0.8", ls="--", lw=1)
    ax.set_xlabel("training episodes")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(f"SARL on {task}", fontsize=9)
    if rows or evals:
        ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run(cfg: DictConfig) -> dict:
    return SARLRun(cfg).train()
