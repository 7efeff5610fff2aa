"""`sarl eval`: a VLA on SARL-Bench tasks through VLATransform, without learning.

``method=zero_shot`` sends the task instruction at every decision (the paper's zero-shot
baseline). ``method=prompt_oracle`` sends the task's hand-written sequence of atomic prompts,
one per decision, then repeats the last one: whether SARL's search space holds a solution.
Writes ``summary.json`` (DESIGN.md section 6 + stage rates, decisions, base steps, VLA queries,
steps/s), ``episodes.csv`` and optionally a video with the prompt written on the frames.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.envs import Compose, RewardSum, StepCounter, TransformedEnv
from tqdm import tqdm

from sarl_torchrl.envs.maniskill import ManiSkillEnv
from sarl_torchrl.envs.oracle import PROMPT_ORACLES
from sarl_torchrl.transforms.vla import VLA_PROMPT_KEY, VLATransform
from sarl_torchrl.utils.outputs import caption, write_run, write_summary

METHODS = ("zero_shot", "prompt_oracle")


def task_settings(task: str) -> dict:
    from importlib.resources import files

    table = OmegaConf.load(files("sarl_torchrl.configs") / "tasks.yaml")
    return OmegaConf.to_container(table.get(task, OmegaConf.create({})))


def make_vla(cfg: DictConfig, seed: int):
    name = cfg.vla.name
    if name == "skill":
        from sarl_torchrl.vla.skill import SkillVLA

        return SkillVLA(action_noise=float(cfg.vla.action_noise), seed=seed, confusions=bool(cfg.vla.confusions))
    if name == "flow":
        from sarl_torchrl.vla.flow import FlowVLA

        return FlowVLA.load(cfg.vla.checkpoint, integration_steps=int(cfg.vla.integration_steps), seed=seed,
                            noise_temperature=float(cfg.vla.noise_temperature))
    raise ValueError(f"unknown vla {name!r}; choose flow or skill")


def high_level_step(cfg: DictConfig, task: str) -> int:
    if cfg.outer_policy.high_level_step is not None:
        return int(cfg.outer_policy.high_level_step)
    hls = task_settings(task).get("high_level_step")
    if hls is None:
        raise ValueError(f"no high_level_step for {task}; set outer_policy.high_level_step")
    return int(hls)


def run_task(task: str, cfg: DictConfig, out: Path) -> dict:
    method = cfg.method
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    n = int(cfg.eval.num_evaluations)
    if n < 1:
        raise ValueError(f"eval.num_evaluations must be >= 1, got {n}")
    if method == "prompt_oracle" and task not in PROMPT_ORACLES:
        raise ValueError(f"no prompt oracle for {task}; known: {sorted(PROMPT_ORACLES)}")
    seed = int(cfg.seed)
    torch.manual_seed(seed)
    # Small per-step networks gain nothing from intra-op threads, and threads thrash when
    # several runs share the CPU (make premise runs them side by side).
    torch.set_num_threads(int(cfg.threads))
    base = ManiSkillEnv(task, sim_backend=cfg.env.sim_backend, reward_mode=cfg.env.reward_mode, image_size=cfg.env.image_size)
    vla = make_vla(cfg, seed)
    hls = high_level_step(cfg, task)
    frames: list = []
    recording = {"on": False, "ep": 0}

    def grab(sent, _next):
        if recording["on"]:
            frames.append(caption(base.render_frame().cpu().numpy(), f"ep {recording['ep']}  prompt: {sent[0]}"))

    vt = VLATransform(vla, high_level_step=hls, policy_chunk_size=int(cfg.outer_policy.policy_chunk_size),
                      on_base_step=grab)
    env = TransformedEnv(base, Compose(vt, StepCounter(), RewardSum()))
    env.set_seed(seed)
    rows = []
    base_total, t0 = 0, time.perf_counter()
    want_video = bool(cfg.video.enabled)
    try:
        for ep in tqdm(range(n), desc=f"{method} {cfg.vla.name} {task}", unit="ep"):
            td = env.reset()
            sequence = [base.instruction] if method == "zero_shot" else PROMPT_ORACLES[task](base.unwrapped)
            ever = {k: False for k in base.stage_names}
            decisions, steps, sent = 0, 0, []
            recording.update(on=want_video and ep < int(cfg.video.episodes), ep=ep)
            while True:
                prompt = sequence[min(decisions, len(sequence) - 1)]
                sent.append(prompt)
                td.set_non_tensor(VLA_PROMPT_KEY, prompt)  # the prompt travels in the tensordict
                td = env.step(td)
                nxt = td["next"]
                decisions += 1
                steps += int(nxt["base_steps"])
                for k in ever:
                    ever[k] |= bool(nxt["stages", k].any())
                if bool(nxt["done"].all()):
                    break
                td = nxt
            base_total += steps
            rows.append({"episode": ep, "success": bool(nxt["success"].all()), "decisions": decisions, "base_steps": steps,
                         "return": float(nxt["episode_reward"].sum()), "prompts": " | ".join(sent),
                         **{f"stage_{k}": v for k, v in ever.items()}})
    finally:
        env.close()
    wall = time.perf_counter() - t0
    rate = float(np.mean([r["success"] for r in rows]))
    summary = {
        "command": "eval", "task": task, "method": method, "seed": seed, "episodes": n,
        "evals": [{"episode": 0, "success_rate": rate, "num_evaluations": n}],
        "final_success_rate": rate,
        "vla": cfg.vla.name, "vla_checkpoint": vla.checkpoint_digest,
        "high_level_step": hls, "policy_chunk_size": vt.policy_chunk_size, "horizon": base.max_episode_steps,
        "stage_rates_at_decision_ends": {k: float(np.mean([r[f"stage_{k}"] for r in rows])) for k in base.stage_names},
        "mean_decisions": float(np.mean([r["decisions"] for r in rows])),
        "mean_base_steps": float(np.mean([r["base_steps"] for r in rows])),
        "vla_queries": vt.num_vla_queries, "base_steps": base_total,
        "wall_time_s": wall, "base_steps_per_s": base_total / wall,
        "prompt_sequence_example": rows[0]["prompts"],
    }
    return write_run(out, summary, rows, frames, fps=int(cfg.video.fps))


def run(cfg: DictConfig) -> dict:
    """What the CLI calls: one writer per output directory, which must not hold a run already."""
    from sarl_torchrl.utils.run_dir import claimed_run

    with claimed_run(cfg.out, cfg, "eval"):
        return _run(cfg)


def _run(cfg: DictConfig) -> dict:
    from sarl_torchrl.envs.tasks import TASKS

    out = Path(cfg.out)
    if cfg.task != "all":
        return run_task(cfg.task, cfg, out)
    per_task = {t: run_task(t, cfg, out / t) for t in TASKS}
    n = int(cfg.eval.num_evaluations)
    mean = float(np.mean([s["final_success_rate"] for s in per_task.values()]))
    summary = {
        "command": "eval", "task": "all", "method": cfg.method, "seed": int(cfg.seed), "episodes": n * len(per_task),
        "evals": [{"episode": 0, "success_rate": mean, "num_evaluations": n * len(per_task)}],
        "final_success_rate": mean, "vla": cfg.vla.name,
        "per_task": {t: {k: s[k] for k in ("final_success_rate", "stage_rates_at_decision_ends", "mean_decisions", "high_level_step", "wall_time_s")}
                     for t, s in per_task.items()},
    }
    write_summary(out, summary)
    return summary
