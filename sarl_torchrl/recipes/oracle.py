"""`sarl oracle`: roll out a task's oracle plan through ManiSkillEnv and report success.

The oracle proves each SARL-Bench task is solvable within its horizon; its episodes are also
what a demo generator looks like. Writes ``summary.json`` (DESIGN.md section 6), one CSV row per
episode, and optionally a captioned video of the first episodes.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from omegaconf import DictConfig
from tqdm import tqdm

from sarl_torchrl.envs.maniskill import ManiSkillEnv
from sarl_torchrl.envs.oracle import OraclePolicy
from sarl_torchrl.utils.outputs import caption, write_run, write_summary


def run_oracle_task(task: str, cfg: DictConfig, out: Path) -> dict:
    n = int(cfg.eval.num_evaluations)
    if n < 1:
        raise ValueError(f"eval.num_evaluations must be >= 1, got {n}")
    env = ManiSkillEnv(task, sim_backend=cfg.env.sim_backend, reward_mode=cfg.env.reward_mode, image_size=cfg.env.image_size)
    policy = OraclePolicy(env)
    env.set_seed(int(cfg.seed))
    rows, frames = [], []
    steps_total, t0 = 0, time.perf_counter()
    want_video = bool(cfg.video.enabled)
    try:
        for ep in tqdm(range(n), desc=f"oracle {task}", unit="ep"):
            td = env.reset()
            policy.reset()
            ever = {k: False for k in env.stage_names}
            ret, length = 0.0, 0
            record = want_video and ep < int(cfg.video.episodes)
            while True:
                td = policy(td)
                td = env.step(td)
                nxt = td["next"]
                length += 1
                ret += float(nxt["reward"].sum())
                for k in ever:
                    ever[k] |= bool(nxt["stages", k].any())
                if record:
                    stage = min(int(policy.stage[0]), len(policy.skills) - 1)
                    name = type(policy.skills[stage]).__name__
                    frames.append(caption(env.render_frame().cpu().numpy(), f"ep {ep}  t {length}  skill {stage}: {name}"))
                if bool(nxt["done"].all()):
                    break
                td = nxt
            steps_total += length
            rows.append(
                {
                    "episode": ep,
                    "success": bool(nxt["success"].all()),
                    "length": length,
                    "return": ret,
                    "plan_finished": bool(policy.plan_done.all()),
                    **{f"stage_{k}": v for k, v in ever.items()},
                }
            )
    finally:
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
        "horizon": env.max_episode_steps,
        "mean_length": float(np.mean([r["length"] for r in rows])),
        "max_length": int(max(r["length"] for r in rows)),
        "stage_rates": {k: float(np.mean([r[f"stage_{k}"] for r in rows])) for k in env.stage_names},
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

    out = Path(cfg.out)
    if cfg.task == "all":
        per_task = {t: run_oracle_task(t, cfg, out / t) for t in TASKS}
        rates = [s["final_success_rate"] for s in per_task.values()]
        n = int(cfg.eval.num_evaluations)
        summary = {
            "command": "oracle",
            "task": "all",
            "method": "oracle",
            "seed": int(cfg.seed),
            "episodes": n * len(per_task),
            "evals": [{"episode": n, "success_rate": float(np.mean(rates)), "num_evaluations": n * len(per_task)}],
            "final_success_rate": float(np.mean(rates)),
            "per_task": {
                t: {k: s[k] for k in ("final_success_rate", "mean_length", "max_length", "horizon", "base_steps_per_s")}
                for t, s in per_task.items()
            },
        }
        write_summary(out, summary)
        return summary
    if cfg.task not in TASKS:
        from sarl_torchrl.envs.oracle import ORACLE_PLANS

        if cfg.task not in ORACLE_PLANS:
            raise SystemExit(f"no oracle plan for task {cfg.task!r}; tasks: all, {', '.join(TASKS)}")
    return run_oracle_task(cfg.task, cfg, out)
