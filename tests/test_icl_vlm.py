"""The ICL-VLM and zero-shot baselines: SceneVLM's next command from history; the harness."""

import json

import torch

from sarl_torchrl.cli import main
from sarl_torchrl.envs.tasks import objects as O
from sarl_torchrl.vlm import Scene, SceneVLM, Turn
from sarl_torchrl.vlm.prompts import fields, render


def _scene(tcp=(0.0, 0.0, 0.2), cube=(0.1, 0.0, 0.02)):
    objects = torch.zeros(2, 12)
    objects[0, :3] = torch.tensor(cube)
    objects[0, O.SHAPE] = O.SHAPES.index("cube")
    objects[0, O.COLOUR] = O.COLOUR_NAMES.index("red")
    objects[0, O.HALF] = torch.tensor([0.02, 0.02, 0.02])
    objects[1, :3] = torch.tensor([-0.1, 0.1, 0.0])
    objects[1, O.SHAPE] = O.SHAPES.index("plate")
    objects[1, O.COLOUR] = O.COLOUR_NAMES.index("green")
    objects[1, O.HALF] = torch.tensor([0.06, 0.06, 0.005])
    state = torch.zeros(8)
    state[:3] = torch.tensor(tcp)
    state[7] = 0.08  # open gripper
    return Scene(objects, state)


INSTR = "put the red cube on the green plate"


def test_next_prompt_is_the_most_plausible_command_and_is_counted():
    vlm = SceneVLM(noise=0.0)
    p = vlm.next_prompt(None, INSTR, [], scene=_scene())
    assert p.startswith("pick up") and "red cube" in p  # empty gripper: pick the instructed object
    assert vlm.num_calls == 1


def test_history_keeps_a_working_command_and_drops_a_stuck_one():
    vlm = SceneVLM(noise=0.0)
    first = vlm.next_prompt(None, INSTR, [], scene=_scene())
    now = _scene(tcp=(0.05, 0.0, 0.1))
    scores = vlm.vocabulary(INSTR, now)
    top, runner_up = sorted(scores, key=scores.get)[-1], sorted(scores, key=scores.get)[-2]
    vlm.PERSIST = scores[top] - scores[runner_up] + 0.1  # a bonus just large enough to matter
    # The arm moved since the runner-up was sent: it seems to work and is kept over the top one.
    moved = [Turn(runner_up, None, _scene(tcp=(0.0, 0.0, 0.2)))]
    assert vlm.next_prompt(None, INSTR, moved, scene=now) == runner_up
    # Nothing moved since: no bonus, the top command again.
    assert vlm.next_prompt(None, INSTR, [Turn(runner_up, None, now)], scene=now) == top
    # Sent four times and nothing moved: it is abandoned.
    still = [Turn(first, None, _scene()) for _ in range(4)]
    assert vlm.next_prompt(None, INSTR, still, scene=_scene()) != first


def test_icl_template_renders_the_history():
    assert {"instruction", "history"} <= fields("icl")
    text = render("icl", INSTR, history=["pick up the red cube", "lift up"])
    assert '1. "pick up the red cube" <image 1>' in text and '2. "lift up" <image 2>' in text and INSTR in text


def test_prompting_runs_evaluate_in_the_shared_harness(tmp_path):
    for method in ("icl_vlm", "zero_shot"):
        out = tmp_path / method
        assert (
            main(
                [
                    "train",
                    f"method={method}",
                    "vla=skill",
                    "task=SARL-PlaceCubeOnPlate-v2",
                    "eval.num_evaluations=2",
                    "video.enabled=false",
                    f"out={out}",
                ]
            )
            == 0
        )
        s = json.loads((out / "summary.json").read_text())
        assert s["learns"] is False and s["episodes"] == 0 and len(s["evals"]) == 1
        assert s["evals"][0]["num_evaluations"] == 2
        if method == "zero_shot":
            assert set(s["prompt_sequence_example"].split(" | ")) == {INSTR} and s["vlm_calls"]["total"] == 0
        else:
            assert s["high_level_step"] == 20 and s["vlm_calls"]["total"] == s["mean_decisions"] * 2


def test_zero_shot_is_one_implementation_on_the_evaluation_layouts(tmp_path):
    """`sarl train method=zero_shot` (the comparison's row) and `sarl eval method=zero_shot` (the premise
    table) run the same episodes: same layouts, same VLA sampling, same rows."""
    import csv

    common = ["method=zero_shot", "vla=flow", "task=SARL-PlaceCubeOnPlate-v2", "eval.num_evaluations=3", "video.enabled=false"]
    assert main(["train", *common, f"out={tmp_path / 'train'}"]) == 0
    assert main(["eval", *common, f"out={tmp_path / 'eval'}"]) == 0
    rows = [list(csv.DictReader(open(tmp_path / d / "episodes.csv"))) for d in ("train", "eval")]
    assert len(rows[0]) == 3 and rows[0] == rows[1]
