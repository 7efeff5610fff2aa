"""`sarl eval`: a VLA on SARL-Bench tasks through VLATransform, without learning.

``method=zero_shot`` sends the task instruction at every decision (the paper's zero-shot
baseline). ``method=prompt_oracle`` sends the task's hand-written sequence of atomic prompts,
one per decision, then repeats the last one: whether SARL's search space holds a solution.
Writes ``summary.json`` (docs/architecture.md, "Run outputs"; + stage rates, decisions, base steps, VLA queries,
steps/s), ``episodes.csv`` and optionally a video with the prompt written on the frames.
"""

from __future__ import annotations

import functools
import time
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf, open_dict
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import Compose, RewardSum, StepCounter, TransformedEnv

from ..configs.checks import ConfigError
from ..envs.maniskill import ManiSkillEnv, registered_horizon
from ..envs.oracle import prompt_oracle
from ..episodes import make_workers
from ..factories import check_parts, high_level_step, import_user_modules, make_vla
from ..transforms.oracle_prompt import ORACLE_PROMPT_KEY, OraclePrompt
from ..transforms.vla import VLA_PROMPT_KEY, VLATransform
from ..utils.outputs import write_csv, write_run, write_summary, write_video
from ..utils.run_dir import claimed_run
from ..vla.base import prompts_from, set_strings
from .methods import rebuild, run_config
from .parts import (
    base_reward_mode,
    each_task,
    first_layout,
    make_base_env,
    observation,
    perception_cost,
    perception_transforms,
    vla_objects_key,
)
from .services import Evaluator, Video

METHODS = ("zero_shot", "prompt_oracle")


class SendPrompt(TensorDictModuleBase):
    """The prompting policies: send ``prompt`` (zero-shot: the instruction) or the text at ``from_key``
    (the prompt oracle's, :class:`~sarl_torchrl.transforms.oracle_prompt.OraclePrompt`) to every env."""

    def __init__(self, prompt: str | None = None, from_key: str | None = None):
        super().__init__()
        if (prompt is None) == (from_key is None):
            raise ValueError("give a prompt or a key to read it from")
        self.prompt, self.from_key = prompt, from_key
        self.in_keys, self.out_keys = ([] if from_key is None else [from_key]), [VLA_PROMPT_KEY]

    def forward(self, td):
        b = int(td.batch_size.numel())
        texts = [self.prompt] * b if self.prompt is not None else prompts_from(td.get(self.from_key), b)
        return set_strings(td, VLA_PROMPT_KEY, texts)


def _prompting_worker(
    task: str,
    cfg: DictConfig,
    reward_mode: str,
    image_size: int,
    render: bool,
    oracle: bool,
    worker: int,
    vla=None,
    on_base_step=None,
):
    """One env worker of a prompting run: ManiSkillEnv -> VLATransform (prompt from the tensordict) [-> OraclePrompt]."""
    torch.set_num_threads(int(cfg.threads))
    import_user_modules(cfg)  # a spawned worker: the user's tasks register here too
    vla = make_vla(cfg, int(cfg.seed)) if vla is None else vla
    base = make_base_env(cfg, worker, image_size, vla, task=task, reward_mode=reward_mode, num_envs=1)
    vt = VLATransform(
        vla,
        high_level_step=high_level_step(cfg, task),
        policy_chunk_size=int(cfg.outer_policy.policy_chunk_size),
        render_image=render,
        on_base_step=None if on_base_step is None else on_base_step(base),  # Video.grabber: frames of this base env
        episode_seeded=int(cfg.seed),
        objects_key=vla_objects_key(cfg),
    )
    check_parts(vla, base)
    extra = [OraclePrompt(prompt_oracle(task))] if oracle else []
    return TransformedEnv(base, Compose(*perception_transforms(cfg, base, task), vt, *extra, StepCounter(), RewardSum()))


def run_prompting(
    task: str,
    cfg: DictConfig,
    policy_of,
    *,
    reward_mode: str,
    image_size: int,
    render: bool = False,
    oracle: bool = False,
    desc: str = "",
) -> dict:
    """``eval.num_evaluations`` episodes of a policy that only prompts, on the fixed evaluation layouts.

    Zero-shot, the prompt oracle and ICL-VLM all run here, through the collector every method
    uses (:class:`~sarl_torchrl.episodes.EpisodeCollector`): episode ``i`` is reset with
    seed ``EVAL_SEED_BASE + i``, the layouts every method is evaluated on, so ``sarl eval`` and
    ``sarl train method=zero_shot`` give the same numbers. ``policy_of(instruction)`` builds the
    policy. Returns the rows, frames (one worker: the first ``video.episodes`` episodes), the
    VLA (of this process) and the stack's facts.
    """
    if int(cfg.eval.num_evaluations) < 1:
        raise ValueError(f"eval.num_evaluations must be >= 1, got {cfg.eval.num_evaluations}")
    workers, video, vla = int(cfg.env.get("num_workers", 1)), Video(), make_vla(cfg, int(cfg.seed))
    if workers == 1:
        env = _prompting_worker(task, cfg, reward_mode, image_size, render, oracle, 0, vla=vla, on_base_step=video.grabber)
        instruction, vt = env.base_env.instruction, next(t for t in env.transform if isinstance(t, VLATransform))
    else:
        env = make_workers(functools.partial(_prompting_worker, task, cfg, reward_mode, image_size, render, oracle), workers)
        meta = ManiSkillEnv(task, sim_backend=cfg.env.sim_backend)  # the task's facts, in this process
        check_parts(vla, meta)
        instruction, vt = meta.instruction, None
        meta.close()
    t0 = time.perf_counter()
    try:  # no isolation: nothing trains here; the run's own streams are the evaluation's
        player = Evaluator(cfg, None, vla, [], video=video)
        record = bool(cfg.video.enabled)
        results = player.episodes(env, policy_of(instruction), greedy=False, record=record, title="ep", desc=desc or task)
    finally:
        env.close()
    keep = ("success", "decisions", "base_steps", "return", "prompts")
    rows = [
        {"episode": i, **{k: r[k] for k in keep}, **{f"stage_{k}": v for k, v in r["stages"].items()}}
        for i, r in enumerate(results)
    ]
    return {
        "rows": rows,
        "frames": video.frames,
        "vla": vla,
        "wall": time.perf_counter() - t0,
        "workers": workers,
        "perception": None if workers > 1 else perception_cost(env, sum(r["decisions"] for r in rows)),
        "vla_queries": vt.num_vla_queries if vt is not None else None,
        "policy_chunk_size": vt.policy_chunk_size
        if vt is not None
        else min(int(cfg.outer_policy.policy_chunk_size), vla.chunk_size),
    }


def run_task(task: str, cfg: DictConfig, out: Path) -> dict:
    method = cfg.method
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if method == "prompt_oracle" and prompt_oracle(task) is None:
        raise ConfigError(
            f"method=prompt_oracle is not allowed for task={task}: it has no prompt-oracle sequence "
            "(a prompt_oracle(self) method on the task class)"
        )
    seed = int(cfg.seed)
    torch.manual_seed(seed)
    # Small per-step networks gain nothing from intra-op threads, and threads thrash when
    # several runs share the CPU (make premise runs them side by side).
    torch.set_num_threads(int(cfg.threads))
    oracle = method == "prompt_oracle"
    policy_of = (lambda _i: SendPrompt(from_key=ORACLE_PROMPT_KEY)) if oracle else (lambda instruction: SendPrompt(instruction))
    run = run_prompting(
        task,
        cfg,
        policy_of,
        reward_mode=base_reward_mode(cfg),
        image_size=int(cfg.env.image_size),
        oracle=oracle,
        desc=f"{method} {cfg.vla.name} {task}",
    )
    rows, wall = run["rows"], run["wall"]
    base_total = sum(r["base_steps"] for r in rows)
    stage_names = [k[len("stage_") :] for k in rows[0] if k.startswith("stage_")]
    rate = float(np.mean([r["success"] for r in rows]))
    summary = {
        "command": "eval",
        "task": task,
        "method": method,
        "seed": seed,
        "episodes": len(rows),
        "evals": [{"episode": 0, "success_rate": rate, "num_evaluations": len(rows)}],
        "final_success_rate": rate,
        "vla": cfg.vla.name,
        "vla_checkpoint": run["vla"].checkpoint_digest,
        "high_level_step": high_level_step(cfg, task),
        "policy_chunk_size": run["policy_chunk_size"],
        "horizon": registered_horizon(task),
        "stage_rates_at_decision_ends": {k: float(np.mean([r[f"stage_{k}"] for r in rows])) for k in stage_names},
        "mean_decisions": float(np.mean([r["decisions"] for r in rows])),
        "mean_base_steps": float(np.mean([r["base_steps"] for r in rows])),
        "vla_queries": run["vla_queries"],
        "base_steps": base_total,
        "env_workers": run["workers"],
        "observation": observation(cfg),
        "perception": run["perception"],
        "wall_time_s": wall,
        "base_steps_per_s": base_total / wall,
        "layouts": "evaluation layouts: episode i reset with seed EVAL_SEED_BASE + i, as in every method's evaluation"
        if not first_layout(cfg)
        else f"evaluation layouts from {first_layout(cfg)}: episode i reset with seed EVAL_SEED_BASE + {first_layout(cfg)} + i",
        "prompt_sequence_example": rows[0]["prompts"],
    }
    return write_run(out, summary, rows, run["frames"], fps=int(cfg.video.fps))


#: What ``sarl eval run=DIR`` may set; everything else is the run's own (it defines the policy).
TRAINED_RUN_KEYS = ("seed", "threads", "out", "eval.", "video.", "env.num_workers")
TRAINED_ONLY = ("eval.deterministic", "eval.greedy_also", "eval.vlm_free", "eval.num_workers")


def run(cfg: DictConfig, overrides: list[str] = ()) -> dict:
    """What the CLI calls: one writer per output directory, which must not hold a run already."""
    given = [o.lstrip("+") for o in overrides if not o.startswith(("run=", "out="))]
    if cfg.get("run") is None:
        trained = [o.split("=")[0] for o in given if o.split("=")[0] in TRAINED_ONLY]
        if trained:
            raise ConfigError(f"{trained[0]} is a trained run's setting: it needs run=DIR")
        with claimed_run(cfg.out, cfg, "eval"):
            return _run(cfg)
    run_dir = Path(cfg.run)
    bad = [o for o in given if not o.startswith(TRAINED_RUN_KEYS)]
    if bad:
        raise ConfigError(
            f"{bad[0]} is not allowed with run=DIR: the run's own settings define its policy (allowed: {', '.join(TRAINED_RUN_KEYS)})"
        )
    # The evaluation's config: the run's, with what was given (and where it writes): its manifest and summary say so.
    ecfg = run_config(run_dir)
    with open_dict(ecfg):
        ecfg.merge_with(OmegaConf.from_dotlist(given))
        ecfg.command, ecfg.run, ecfg.out, ecfg.resume = "eval", str(run_dir), str(cfg.out), False
    with claimed_run(cfg.out, ecfg, "eval"):
        return evaluate_trained_run(run_dir, ecfg)


def evaluate_trained_run(run_dir: Path, cfg: DictConfig) -> dict:
    """``sarl eval run=DIR``: the learned policy of a training run's last checkpoint, evaluated as the run
    evaluates (its isolation, passes and ``evals.csv`` rows) under ``cfg`` (the run's config with the
    evaluation's keys). With the run's own settings it makes the run's last evaluation again
    (the checkpoint is written after it)."""
    out = Path(cfg.out)
    run_cfg, mod, loaded = rebuild(run_dir, out)
    rows: list[dict] = []
    entry = mod.evaluate_checkpoint(run_cfg, cfg, loaded, rows, record=bool(cfg.video.enabled))
    write_csv(out / "evals.csv", rows)
    if loaded.video.frames:
        write_video(out / "video.mp4", loaded.video.frames, fps=int(cfg.video.fps))
    first = first_layout(cfg)
    summary = {
        "command": "eval",
        "task": run_cfg.task,
        "method": run_cfg.method,
        "seed": int(cfg.seed),
        "run": str(run_dir),
        "after_episode": loaded.progress.episode,
        "episodes": int(cfg.eval.num_evaluations),
        "evals": [entry],
        "final_success_rate": entry["success_rate"],
        "vla": run_cfg.vla.name,
        "vla_checkpoint": loaded.task.vla.checkpoint_digest,
        "layouts": f"evaluation layouts {first}..{first + int(cfg.eval.num_evaluations) - 1} (seed EVAL_SEED_BASE + layout)",
        "config": OmegaConf.to_container(cfg, resolve=True),
    }
    write_summary(out, summary)
    return summary


def _run(cfg: DictConfig) -> dict:
    if isinstance(cfg.task, str) and cfg.task != "all":
        return run_task(cfg.task, cfg, Path(cfg.out))
    keys = ("final_success_rate", "stage_rates_at_decision_ends", "mean_decisions", "high_level_step", "wall_time_s")
    return each_task(cfg, run_task, "eval", str(cfg.method), keys, at=0, vla=cfg.vla.name)
