"""Env speed on this machine: ManiSkillEnv overhead and the cost of a rendered frame.

Prints ratios against a baseline run in the same process (raw ManiSkill ``step``), and writes
``benchmarks/results/env_speed.json``. Not a test: numbers depend on the machine.

    .venv/bin/python benchmarks/env_speed.py [--task SARL-PlaceCubeOnPlate-v2] [--steps 400]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
from tqdm import trange

from sarl_torchrl.envs.maniskill import ManiSkillEnv


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--task", default="SARL-PlaceCubeOnPlate-v2")
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--frames", type=int, default=40)
    args = ap.parse_args()
    torch.set_num_threads(1)

    env = ManiSkillEnv(args.task, image="on_demand", max_episode_steps=10**6)
    u = env.unwrapped
    td = env.reset()
    zero = torch.zeros(1, 7)

    t = time.perf_counter()
    for _ in trange(args.steps, desc="raw ManiSkill step"):
        u.step(zero)
    raw = (time.perf_counter() - t) / args.steps

    td.set("action", zero[0])
    t = time.perf_counter()
    for _ in trange(args.steps, desc="ManiSkillEnv step (state obs)"):
        td = env.step(td)["next"]
        td.set("action", zero[0])
    wrapped = (time.perf_counter() - t) / args.steps

    env.render_image()  # first frame compiles shaders
    t = time.perf_counter()
    for _ in trange(args.frames, desc="render 64x64 frame"):
        u.step(zero)
        env.render_image()
    frame = (time.perf_counter() - t) / args.frames - raw
    env.close()

    res = {
        "task": args.task,
        "raw_step_ms": raw * 1e3,
        "wrapped_step_ms": wrapped * 1e3,
        "wrapped_steps_per_s": 1 / wrapped,
        "render_frame_ms": frame * 1e3,
        "wrapper_overhead_ratio": wrapped / raw,
        "frame_to_step_ratio": frame / wrapped,
    }
    out = Path(__file__).parent / "results"
    out.mkdir(exist_ok=True)
    (out / "env_speed.json").write_text(json.dumps(res, indent=2) + "\n")
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
