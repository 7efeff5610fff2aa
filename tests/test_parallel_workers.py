"""Env workers: a ParallelEnv of ``ManiSkillEnv -> VLATransform`` under one prompt cache.

Two worker processes, each reading its env's prompt from the tensordict, give the same
transitions as the same seeds and prompts run one after another in this process.
"""

import functools

import torch
from torchrl.envs import ParallelEnv, TransformedEnv
from torchrl.envs.utils import step_mdp

from sarl_torchrl.envs.maniskill import ManiSkillEnv
from sarl_torchrl.transforms.vla import VLATransform
from sarl_torchrl.vla import SkillVLA
from sarl_torchrl.vla.base import set_strings

TASK = "SARL-PlaceCubeOnPlate-v1"
SEEDS = (11, 12)
PROMPTS = {11: ["pick up the red cube", "place it on the green plate", "reset to home"],
           12: ["pick up the red cube", "reset to home", "move left"]}


def make_worker(seed: int):
    base = ManiSkillEnv(TASK)
    base.set_seed(seed)  # applied at the first reset
    return TransformedEnv(base, VLATransform(SkillVLA(seed=seed), high_level_step=40, policy_chunk_size=5))


def _keep(td):
    return {"state": td["observation", "state"].clone(), "objects": td["observation", "objects"].clone(),
            "reward": td["reward"].clone(), "done": td["done"].clone(), "steps": td["base_steps"].clone()}


def test_two_workers_equal_the_same_seeds_run_one_after_another():
    penv = ParallelEnv(2, [functools.partial(make_worker, s) for s in SEEDS])
    try:
        td = penv.reset()
        parallel = []
        for t in range(3):
            set_strings(td, "vla_prompt", [PROMPTS[s][t] for s in SEEDS])
            td = penv.step(td)
            parallel.append(_keep(td["next"]))
            assert list(td["next", "prompt"]) == [PROMPTS[s][t] for s in SEEDS]
            td = step_mdp(td)
    finally:
        penv.close()
    for w, seed in enumerate(SEEDS):
        env = make_worker(seed)
        try:
            td = env.reset()
            for t in range(3):
                td.set_non_tensor("vla_prompt", PROMPTS[seed][t])
                td = env.step(td)
                alone = _keep(td["next"])
                for k, v in alone.items():
                    assert torch.equal(parallel[t][k][w], v), (seed, t, k)
                td = step_mdp(td)
        finally:
            env.close()
