"""`sarl oracle`: a task's scripted oracle plan, run through the episode collector, and its success.

The oracle proves each SARL-Bench task is solvable within its horizon; its episodes are also
what a demo generator looks like. It runs like every method: :class:`~sarl_torchrl.episodes.EpisodeCollector`
over ``ManiSkillEnv -> RewardSum`` with :class:`~sarl_torchrl.envs.oracle.OraclePolicy` (one
base step per collector batch), on scheduled layouts: episode ``i`` is reset from seed
``EVAL_SEED_BASE + seed * TRAIN_SEED_STRIDE + i``, so ``seed=0`` scores the plan on the evaluation
layouts every method is scored on. Writes ``summary.json`` (docs/architecture.md, "Run outputs"), one CSV row
per episode, and optionally a captioned video of the first episodes.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig
from torchrl.envs import Compose, RewardSum, Transform, TransformedEnv
from tqdm import tqdm

from ..envs.maniskill import ManiSkillEnv
from ..envs.oracle import OraclePolicy, oracle_plan
from ..episodes import EpisodeCollector
from ..factories import import_user_modules
from ..utils.outputs import caption, write_run
from .parts import EVAL_SEED_BASE, TRAIN_SEED_STRIDE, base_reward_mode, each_task


class _AfterStep(Transform):
    """Calls ``callback(next_td)`` after every base step, before a collector's reset (video frames)."""

    def __init__(self, callback):
        super().__init__()
        self.callback = callback

    def _step(self, tensordict, next_tensordict):
        self.callback(next_tensordict)
        return next_tensordict


def run_oracle_task(task: str, cfg: DictConfig, out: Path) -> dict:
    n = int(cfg.eval.num_evaluations)
    if n < 1:
        raise ValueError(f"eval.num_evaluations must be >= 1, got {n}")
    base = ManiSkillEnv(task, sim_backend=cfg.env.sim_backend, reward_mode=base_reward_mode(cfg), image_size=cfg.env.image_size)
    policy = OraclePolicy(base)
    frames: list[np.ndarray] = []
    shown = {"episode": 0, "t": 0}

    def grab(_next):
        shown["t"] += 1
        if bool(cfg.video.enabled) and shown["episode"] < int(cfg.video.episodes):
            stage = min(int(policy.stage[0]), len(policy.skills) - 1)
            label = f"ep {shown['episode']}  t {shown['t']}  skill {stage}: {type(policy.skills[stage]).__name__}"
            frames.append(caption(base.render_frame().cpu().numpy(), label))

    env = TransformedEnv(base, Compose(RewardSum(), _AfterStep(grab)))
    stream = EpisodeCollector(env, policy, base_seed=EVAL_SEED_BASE + int(cfg.seed) * TRAIN_SEED_STRIDE)
    rows, steps_total, t0 = [], 0, time.perf_counter()
    bar = tqdm(total=n, desc=f"oracle {task}", unit="ep")
    try:
        while len(rows) < n:
            with torch.no_grad():
                _, finished = stream.step()
            for f in finished:  # before the next call: the policy still holds the finished plan
                steps_total += f["base_steps"]
                rows.append(
                    {
                        "episode": f["episode_index"],
                        "success": f["success"],
                        "length": f["base_steps"],
                        "return": f["return"],
                        "plan_finished": bool(policy.plan_done.all()),
                        **{f"stage_{k}": bool(v) for k, v in f["stages"].items()},
                    }
                )
                shown.update(episode=f["episode_index"] + 1, t=0)
                bar.update(1)
    finally:
        bar.close()
        stream.shutdown()
        env.close()
    wall = time.perf_counter() - t0
    rate = float(np.mean([r["success"] for r in rows]))
    summary = {
        "command": "oracle",
        "task": task,
        "method": "oracle",
        "seed": int(cfg.seed),
        "episodes": n,
        "evals": [{"episode": n, "success_rate": rate, "num_evaluations": n}],
        "final_success_rate": rate,
        "horizon": base.max_episode_steps,
        "mean_length": float(np.mean([r["length"] for r in rows])),
        "max_length": int(max(r["length"] for r in rows)),
        "stage_rates": {k: float(np.mean([r.get(f"stage_{k}", False) for r in rows])) for k in base.stage_names},
        "layouts": f"seeds {EVAL_SEED_BASE + int(cfg.seed) * TRAIN_SEED_STRIDE} + episode",
        "base_steps": steps_total,
        "wall_time_s": wall,
        "base_steps_per_s": steps_total / wall,
    }
    return write_run(out, summary, rows, frames, fps=int(cfg.video.fps))


def run(cfg: DictConfig) -> dict:
    """What the CLI calls: one writer per output directory, which must not hold a run already."""
    from sarl_torchrl.utils.run_dir import claimed_run

    with claimed_run(cfg.out, cfg, "oracle"):
        return _run(cfg)


def _run(cfg: DictConfig) -> dict:
    from sarl_torchrl.envs.tasks import TASKS

    import_user_modules(cfg)
    if not isinstance(cfg.task, str) or cfg.task == "all":
        keys = ("final_success_rate", "mean_length", "max_length", "horizon", "base_steps_per_s")
        return each_task(cfg, run_oracle_task, "oracle", "oracle", keys, at=int(cfg.eval.num_evaluations))
    if oracle_plan(cfg.task) is None:
        raise SystemExit(
            f"no oracle plan for task {cfg.task!r} (declare oracle_plan(self) on its class); "
            f"tasks with one: all, {', '.join(TASKS)}"
        )
    return run_oracle_task(cfg.task, cfg, Path(cfg.out))
