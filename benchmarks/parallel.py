"""Decisions per second of the SARL env stack with 1 and 2 CPU env workers, in one process.

    python benchmarks/parallel.py [--task ID] [--vla flow|skill] [--decisions N]

The stack is the one many-env SARL uses: ``ParallelEnv`` workers each run
``ManiSkillEnv -> VLATransform`` (the VLA in the worker, queried every 5 base steps), and the
learner's process holds the prompt cache and the VLM (``SemanticActionSpace`` with ``SceneVLM``)
on top; every env sends the task instruction (see :func:`run`). Each configuration first warms up (worker start-up,
first episodes), then is timed over ``--decisions`` decisions per worker with
``step_and_maybe_reset`` (a worker whose episode ends resets in the same round trip). Prints a table and, last, ``speedup_2_vs_1 <ratio>``; writes
``benchmarks/results/parallel.json``.
"""

from __future__ import annotations

import argparse
import functools
import json
import time
from pathlib import Path

import torch
from torchrl.envs import ActionMask, Compose, ParallelEnv, StepCounter, TransformedEnv

HLS = 60


def worker(task: str, vla_name: str, seed: int):
    """One env worker: ManiSkillEnv -> VLATransform, the VLA living in the worker."""
    torch.set_num_threads(1)
    from sarl_torchrl.envs.maniskill import ManiSkillEnv
    from sarl_torchrl.transforms.vla import VLATransform

    if vla_name == "flow":
        from sarl_torchrl.vla.flow import FlowVLA

        vla = FlowVLA.load(None, seed=seed)
    else:
        from sarl_torchrl.vla.skill import SkillVLA

        vla = SkillVLA(seed=seed)
    base = ManiSkillEnv(task)
    base.set_seed(seed)
    return TransformedEnv(base, VLATransform(vla, high_level_step=HLS, policy_chunk_size=5))


def stack(n: int, task: str, vla_name: str) -> TransformedEnv:
    from sarl_torchrl.envs.maniskill import ManiSkillEnv
    from sarl_torchrl.transforms.prompt_space import SemanticActionSpace
    from sarl_torchrl.vlm.scripted import SceneVLM

    instruction = ManiSkillEnv(task).instruction
    # use_buffers=False: the parent blocks on the workers' pipes; with shared buffers it spin-polls
    # and takes one of this machine's two cores from the workers (measured: 1.35x instead of ~1.8x).
    workers = ParallelEnv(n, [functools.partial(worker, task, vla_name, 1000 + i) for i in range(n)], use_buffers=False)
    space = SemanticActionSpace(SceneVLM(seed=0), [""] * 32, instruction, max_candidates=4)
    return TransformedEnv(workers, Compose(space, ActionMask(), StepCounter()))


def run(env: TransformedEnv, decisions: int) -> tuple[int, float]:
    """``decisions`` decisions per worker; (decisions taken, seconds).

    Every env sends the task instruction (as an operator would; the VLM still refreshes every
    env's candidates at each decision), so each decision costs the same whatever the number of
    workers: random candidates made the two configurations run different prompt mixes, and the
    ratio swung between 1.4 and 2.0 from one run to the next.
    """
    space = env.transform[0]
    slot = space.cache.add([space.instruction])[0]
    td = env.reset()
    taken, t0 = 0, time.perf_counter()
    for _ in range(decisions):
        td.set("action", torch.full(td.batch_size, slot, dtype=torch.long))
        # TorchRL's collector step: a worker whose episode ended resets in the same round trip,
        # while the others step (a separate reset call would leave them idle meanwhile).
        with space.operator():
            _, td = env.step_and_maybe_reset(td)
        taken += int(td.batch_size.numel())
    return taken, time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="SARL-RightPlateAndBin-v3")
    ap.add_argument("--vla", default="flow", choices=["flow", "skill"])
    ap.add_argument("--decisions", type=int, default=24, help="timed decisions per worker")
    ap.add_argument("--warmup", type=int, default=4, help="untimed decisions per worker first")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    rows = []
    for n in (1, 2):
        env = stack(n, a.task, a.vla)
        try:
            run(env, a.warmup)
            taken, secs = run(env, a.decisions)
        finally:
            env.close()
        rows.append({"workers": n, "decisions": taken, "seconds": secs, "decisions_per_s": taken / secs})
        print(f"workers {n}: {taken} decisions in {secs:.1f} s = {taken / secs:.2f} decisions/s", flush=True)
    speedup = rows[1]["decisions_per_s"] / rows[0]["decisions_per_s"]
    out = Path(__file__).parent / "results" / "parallel.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(
        json.dumps(
            {
                "command": "python benchmarks/parallel.py " + " ".join(argv or []),
                "task": a.task,
                "vla": a.vla,
                "high_level_step": HLS,
                "rows": rows,
                "speedup_2_vs_1": speedup,
                "cpu_cores": __import__("os").cpu_count(),
            },
            indent=2,
        )
        + "\n"
    )
    print(f"speedup_2_vs_1 {speedup:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
