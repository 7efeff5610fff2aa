"""`sarl eval`: zero-shot and prompt-oracle runs through VLATransform, summary schema, errors."""

import json

import pytest

from sarl_torchrl.cli import main
from sarl_torchrl.envs.oracle import PROMPT_ORACLES, oracle_prompts
from sarl_torchrl.envs.tasks import TASKS, selected_tasks
from sarl_torchrl.vla import grammar as G

REQUIRED = {"command", "task", "method", "seed", "episodes", "evals", "final_success_rate"}


def test_prompt_oracle_with_skill_vla_solves_place_cube(tmp_path):
    rc = main(
        [
            "eval",
            "method=prompt_oracle",
            "vla=skill",
            "task=SARL-PlaceCubeOnPlate-v2",
            "eval.num_evaluations=2",
            f"out={tmp_path}",
        ]
    )
    assert rc == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert REQUIRED <= set(s) and s["method"] == "prompt_oracle" and s["vla"] == "skill"
    assert s["final_success_rate"] == 1.0 and s["mean_decisions"] <= 2
    assert s["prompt_sequence_example"].startswith("pick up the red cube | place it on the green plate")
    assert (tmp_path / "episodes.csv").exists()


def test_zero_shot_sends_the_instruction(tmp_path):
    # the grid's reward (stage_progress, a transform on top of ManiSkill's sparse reward) is accepted here too
    args = [
        "eval",
        "method=zero_shot",
        "vla=skill",
        "task=SARL-StackTower-v2",
        "eval.num_evaluations=1",
        "env.reward_mode=stage_progress",
    ]
    rc = main([*args, f"out={tmp_path}"])
    assert rc == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert set(s["prompt_sequence_example"].split(" | ")) == {"stack the red, green and blue cubes, red at the bottom"}
    assert s["final_success_rate"] == 0.0  # the compound instruction falls into a wrong mode
    assert "EVAL_SEED_BASE + i" in s["layouts"]
    args = ["eval", "method=zero_shot", "vla=skill", "task=SARL-PlaceCubeOnPlate-v2", "eval.num_evaluations=1"]
    assert main([*args, "eval.first_layout=5", f"out={tmp_path / 'later'}"]) == 0  # new layouts: the summary says which
    assert "EVAL_SEED_BASE + 5 + i" in json.loads((tmp_path / "later" / "summary.json").read_text())["layouts"]


def test_a_task_list_runs_each_task_into_its_own_directory(tmp_path):
    # task=[a,b] reaches the recipe as an OmegaConf ListConfig (it was once taken for one task id).
    tasks = ["SARL-PlaceCubeOnPlate-v2", "SARL-StackTower-v2"]
    rc = main(
        ["eval", "method=prompt_oracle", "vla=skill", f"task=[{','.join(tasks)}]", "eval.num_evaluations=1", f"out={tmp_path}"]
    )
    assert rc == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["task"] == tasks and list(s["per_task"]) == tasks and s["episodes"] == 2
    for t in tasks:
        assert json.loads((tmp_path / t / "summary.json").read_text())["task"] == t


def test_selected_tasks_reads_an_id_a_list_or_all():
    from omegaconf import OmegaConf

    assert selected_tasks("all") == list(TASKS)
    assert selected_tasks("SARL-StackTower-v2") == ["SARL-StackTower-v2"]
    assert selected_tasks(OmegaConf.create({"t": ["a", "b"]}).t) == ["a", "b"]
    with pytest.raises(ValueError, match="non-empty list"):
        selected_tasks([])


def test_bad_method_is_an_error(tmp_path):
    assert main(["eval", "method=nope", "vla=skill", f"out={tmp_path}", "eval.num_evaluations=1"]) == 2  # no such config
    with pytest.raises(ValueError, match="method"):  # a training method is not an eval mode
        main(["eval", "method=dsrl", "vla=skill", f"out={tmp_path}", "eval.num_evaluations=1"])
    assert main(["eval", "vla=nonexistent"]) == 2


def test_every_task_has_a_prompt_oracle_of_known_atomic_prompts():
    assert set(PROMPT_ORACLES) == set(TASKS)
    for seq in [oracle_prompts(PROMPT_ORACLES[t](None)) for t in TASKS if "Leftmost" not in t]:
        assert all(G.parse(p).mode in ("pick", "place") for p in seq)


def test_video_has_one_captioned_frame_per_base_step(tmp_path):
    import cv2

    rc = main(
        [
            "eval",
            "method=prompt_oracle",
            "vla=skill",
            "task=SARL-PlaceCubeOnPlate-v2",
            "eval.num_evaluations=1",
            "video.enabled=true",
            "video.episodes=1",
            f"out={tmp_path}",
        ]
    )
    assert rc == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    cap = cv2.VideoCapture(str(tmp_path / "video.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == s["base_steps"]
