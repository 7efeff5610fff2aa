"""Env workers: a ParallelEnv of ``ManiSkillEnv -> VLATransform`` under one prompt cache.

Two worker processes, each reading its env's prompt from the tensordict, give the same
transitions as the same seeds and prompts run one after another in this process.
"""

import pytest
import torch
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import step_mdp

from sarl_torchrl.envs.maniskill import ManiSkillEnv
from sarl_torchrl.transforms.vla import VLATransform
from sarl_torchrl.vla import SkillVLA
from sarl_torchrl.vla.base import set_strings

TASK = "SARL-PlaceCubeOnPlate-v2"
SEEDS = (11, 12)
PROMPTS = {
    11: ["pick up the red cube", "place it on the green plate", "reset to home"],
    12: ["pick up the red cube", "reset to home", "move left"],
}


def make_worker(seed: int):
    base = ManiSkillEnv(TASK)
    base.set_seed(seed)  # applied at the first reset
    return TransformedEnv(base, VLATransform(SkillVLA(seed=seed), high_level_step=40, policy_chunk_size=5))


def _keep(td):
    return {
        "state": td["observation", "state"].clone(),
        "objects": td["observation", "objects"].clone(),
        "reward": td["reward"].clone(),
        "done": td["done"].clone(),
        "steps": td["base_steps"].clone(),
    }


def make_seeded_worker(w: int):
    return make_worker(SEEDS[w])


def test_two_workers_equal_the_same_seeds_run_one_after_another_and_keep_the_learners_threads():
    """Through make_workers (the recipes' path); TorchRL's ParallelEnv, left alone, would drop this
    process to max(1, threads - workers) threads when its workers start."""
    from sarl_torchrl.episodes import make_workers

    before = torch.get_num_threads()
    torch.set_num_threads(2)
    penv = make_workers(make_seeded_worker, 2)
    try:
        td = penv.reset()
        assert torch.get_num_threads() == 2
        parallel = []
        for t in range(3):
            set_strings(td, "vla_prompt", [PROMPTS[s][t] for s in SEEDS])
            td = penv.step(td)
            parallel.append(_keep(td["next"]))
            assert list(td["next", "prompt"]) == [PROMPTS[s][t] for s in SEEDS]
            td = step_mdp(td)
    finally:
        penv.close()
        torch.set_num_threads(before)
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


# ---------------------------------------------------------------- the recipes on 2 workers
TINY = [
    "task=SARL-PlaceCubeOnPlate-v2",
    "train.num_episodes=4",
    "train.learning_starts=2",
    "train.multi_grad_step=2",
    "train.offline_multi_grad_step=1",
    "sac.num_qs=2",
    "sac.batch_size=8",
    "eval.eval_every=4",
    "eval.num_evaluations=2",
    "logger.wandb=false",
    "threads=1",
    "video.enabled=false",
]


def _csv(path):
    import csv

    with open(path) as f:
        return list(csv.DictReader(f))


def test_sarl_eval_on_two_workers_equals_one(tmp_path):
    """The same episodes (layouts, FlowVLA's sampling), whichever worker plays them."""
    from sarl_torchrl.cli import main

    args = [
        "eval",
        "method=zero_shot",
        "vla=flow",
        "task=SARL-PlaceCubeOnPlate-v2",
        "eval.num_evaluations=3",
        "video.enabled=false",
    ]
    assert main([*args, "env.num_workers=1", f"out={tmp_path / 'one'}"]) == 0
    assert main([*args, "env.num_workers=2", f"out={tmp_path / 'two'}"]) == 0
    one, two = _csv(tmp_path / "one" / "episodes.csv"), _csv(tmp_path / "two" / "episodes.csv")
    assert len(one) == 3 and one == two


@pytest.mark.parametrize("method", ["sarl", "dsrl"])
def test_train_on_two_workers(tmp_path, method):
    import json

    from sarl_torchrl.cli import main

    out = tmp_path / method
    # Training on 2 workers; its evaluation in this process (evaluation on workers: the test above
    # and tests/test_eval_isolation.py).
    assert main(["train", f"method={method}", *TINY, "env.num_workers=2", "eval.num_workers=1", f"out={out}"]) == 0
    s = json.loads((out / "summary.json").read_text())
    rows = _csv(out / "episodes.csv")
    assert s["episodes"] == 4 and len(rows) == 4
    assert sorted(int(r["episode_index"]) for r in rows) == [0, 1, 2, 3]
    assert [r["mode"] for r in sorted(rows, key=lambda r: int(r["episode_index"]))] == ["random"] * 2 + ["policy"] * 2
    # Every finished episode's decisions are in the buffer (plus those of episodes still running at the end).
    assert s["transitions"] >= sum(int(r["decisions"]) for r in rows)
    assert s["grad_steps"] > 0 and [e["episode"] for e in s["evals"]] == [4]
