"""Oracle plans and the `sarl oracle` command."""

import json
from pathlib import Path

import pytest
import torch

from sarl_torchrl.cli import main
from sarl_torchrl.envs.oracle import ORACLE_PLANS
from sarl_torchrl.envs.tasks import TASKS


def test_every_task_has_an_oracle_plan():
    assert set(TASKS) <= set(ORACLE_PLANS)


def test_cli_oracle_writes_summary_and_episodes(tmp_path):
    out = tmp_path / "run"
    rc = main(["oracle", "task=SARL-PlaceCubeOnPlate-v2", "eval.num_evaluations=2", "seed=1", f"out={out}"])
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    for key in ("command", "task", "method", "seed", "episodes", "evals", "final_success_rate"):
        assert key in s
    assert s["command"] == "oracle" and s["seed"] == 1 and s["episodes"] == 2
    assert s["evals"][0]["num_evaluations"] == 2
    assert s["final_success_rate"] == 1.0
    assert s["max_length"] <= s["horizon"]
    rows = (out / "episodes.csv").read_text().strip().splitlines()
    assert len(rows) == 3 and rows[0].startswith("episode,success,length")


@pytest.mark.render
def test_cli_oracle_video(tmp_path):
    import cv2

    out = tmp_path / "vid"
    assert main(["oracle", "task=SARL-PlaceCubeOnPlate-v2", "eval.num_evaluations=1", "video.enabled=true", f"out={out}"]) == 0
    cap = cv2.VideoCapture(str(out / "video.mp4"))
    ok, frame = cap.read()
    assert ok and frame.shape[0] == 384 and frame.std() > 10


def test_the_collector_restarts_the_plan_at_each_scheduled_episode():
    """sarl oracle's collector (plan restarted from ``episode_index``) = explicit resets by hand."""
    from torchrl.envs import RewardSum, TransformedEnv

    from sarl_torchrl.envs.maniskill import ManiSkillEnv
    from sarl_torchrl.envs.oracle import OraclePolicy
    from sarl_torchrl.episodes import EpisodeCollector

    task, base_seed, n = "SARL-PlaceCubeOnPlate-v2", 123, 2
    env = ManiSkillEnv(task)
    policy = OraclePolicy(env)
    stream = EpisodeCollector(TransformedEnv(env, RewardSum()), policy, base_seed=base_seed)
    got = []
    while len(got) < n:
        _, finished = stream.step()
        got += [(f["success"], f["base_steps"]) for f in finished]
    stream.shutdown()
    env.close()
    env = ManiSkillEnv(task)
    policy = OraclePolicy(env)
    by_hand = []
    for e in range(n):
        env.set_seed(base_seed + e)
        td = env.reset()
        policy.reset()
        steps = 0
        while True:
            td = env.step(policy(td))["next"]
            steps += 1
            if bool(td["done"]):
                break
        by_hand.append((bool(td["success"]), steps))
    env.close()
    assert got == by_hand and all(ok for ok, _ in got)


def test_cli_rejects_bad_input(tmp_path, capsys):
    assert main(["oracle", "no_such_key=3", f"out={tmp_path}"]) == 2
    assert main(["oracle", "justaword"]) == 2
    assert main(["frobnicate"]) == 2
    with pytest.raises(SystemExit, match="no oracle plan"):
        main(["oracle", "task=PickCube-v1", f"out={tmp_path}"])


SWEEP = Path(__file__).parents[1] / "docs" / "results" / "oracle"  # `make oracle-all`: 20 seeded episodes per task
SAME_AS_SWEEP = 5  # episodes re-played here (a task or plan change alters the first ones too; 10 took twice the time)


@pytest.mark.parametrize("task", list(TASKS))
def test_the_shipped_oracle_sweep_solves_each_task_in_90_percent_and_is_todays(task, tmp_path):
    """The sweep solves >= 90% of its 20 seeded episodes within the horizon, and its first 5 come
    back row for row from today's task and oracle code (a changed task must re-make the sweep)."""
    shipped = json.loads((SWEEP / task / "summary.json").read_text())
    assert shipped["episodes"] == 20 and shipped["final_success_rate"] >= 0.9, shipped
    assert shipped["max_length"] <= shipped["horizon"]
    assert main(["oracle", f"task={task}", f"eval.num_evaluations={SAME_AS_SWEEP}", "seed=0", f"out={tmp_path}"]) == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["horizon"] == shipped["horizon"] and s["max_length"] <= s["horizon"]
    today = (tmp_path / "episodes.csv").read_text().splitlines()
    assert today == (SWEEP / task / "episodes.csv").read_text().splitlines()[: SAME_AS_SWEEP + 1]


def test_closed_loop_prompt_oracle_retries_a_missed_step():
    """PromptStep oracles send the first step not done in the current state (SARL-Bench v2)."""
    from sarl_torchrl.envs.oracle import PromptStep, next_prompt, oracle_prompts, pick_and_place

    class Scene:  # what the oracle reads: stage flags and what is grasped
        def __init__(self):
            self.flags, self.held = {"a_placed": False, "b_placed": False}, None

        def evaluate(self):
            return {k: torch.tensor([v]) for k, v in self.flags.items()}

        def is_grasped(self, obj):
            return torch.tensor([self.held == obj])

    steps = pick_and_place("a", "pick up a", "place a", "a_placed") + pick_and_place("b", "pick up b", "place b", "b_placed")
    u = Scene()
    assert oracle_prompts(steps) == ["pick up a", "place a", "pick up b", "place b"]
    assert next_prompt(steps, u, 0) == "pick up a"
    u.held = "a"
    assert next_prompt(steps, u, 1) == "place a"
    u.held = None  # the place missed: a lies beside its target, so pick it up again
    assert next_prompt(steps, u, 2) == "pick up a"
    u.flags["a_placed"] = True
    assert next_prompt(steps, u, 3) == "pick up b"
    u.flags["b_placed"] = True
    assert next_prompt(steps, u, 4) == "place b"  # all done: the last prompt repeats
    # Open-loop strings: decision t sends prompt t; a mix is refused.
    assert next_prompt(["x", "y"], None, 0) == "x" and next_prompt(["x", "y"], None, 5) == "y"
    with pytest.raises(TypeError):
        next_prompt(["x", PromptStep("y", lambda u: False)], u, 0)
