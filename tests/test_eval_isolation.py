"""Evaluation never changes training: any `eval_every`, `num_evaluations`, `greedy_also`, `vlm_free` or `eval.num_workers`
(the last with FlowVLA, whose construction draws random numbers: see its test).

The same seed is trained three times with different evaluation schedules, for long enough to pass
the first learning update while the prompt cache is still filling (the phase in which evaluation
episodes used to add prompts and draw from the VLM's and torch's random streams). The training
rows of `episodes.csv`, the replay buffer and the final Q parameters must be identical.
"""

import csv
import json

import pytest
import torch

from sarl_torchrl.cli import main

TINY = [
    "vla=skill",
    "task=SARL-PlaceCubeOnPlate-v2",
    "train.learning_starts=2",
    "train.multi_grad_step=2",
    "train.offline_multi_grad_step=1",
    "sac.num_qs=2",
    "sac.batch_size=8",
    "logger.wandb=false",
    "threads=1",
    "video.enabled=false",
    "train.num_episodes=4",
]
SCHEDULES = {
    "rare": ["eval.eval_every=4", "eval.num_evaluations=1"],
    "often": ["eval.eval_every=1", "eval.num_evaluations=1"],
    "often_greedy": [
        "eval.eval_every=2",
        "eval.num_evaluations=2",
        "eval.greedy_also=true",
        "eval.at_start=true",
        "eval.vlm_free=true",
    ],
}


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def _state(run):
    return torch.load(run / "checkpoint" / "state.pt", weights_only=True)  # a run's checkpoint needs no pickle


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("isolation")
    for name, schedule in SCHEDULES.items():
        assert main(["train", *TINY, *schedule, f"out={root / name}"]) == 0
    return {name: root / name for name in SCHEDULES}


def test_training_rows_are_identical_whatever_the_evaluation_schedule(runs):
    rows = {name: _rows(d / "episodes.csv") for name, d in runs.items()}
    assert [r["mode"] for r in rows["rare"]] == ["random", "random", "policy", "policy"]
    for name in ("often", "often_greedy"):
        assert rows[name] == rows["rare"], name
    summaries = {name: json.loads((d / "summary.json").read_text()) for name, d in runs.items()}
    # The cache was still filling: evaluation's proposals would have joined it.
    assert not all(summaries["rare"]["prompt_cache"])
    for name in ("often", "often_greedy"):
        s = summaries[name]
        assert s["prompt_cache"] == summaries["rare"]["prompt_cache"], name
        assert s["grad_steps"] == summaries["rare"]["grad_steps"] and s["transitions"] == summaries["rare"]["transitions"]
        assert s["vlm_calls"]["training"] == summaries["rare"]["vlm_calls"]["training"]
        assert s["vlm_calls"]["evaluation"] > summaries["rare"]["vlm_calls"]["evaluation"]
    assert [e["episode"] for e in summaries["often_greedy"]["evals"]] == [0, 2, 4]
    assert all("greedy_success_rate" in e for e in summaries["often_greedy"]["evals"])
    # VLM-free deployment: the same layouts over every cached prompt, and not one VLM call.
    for e in summaries["often_greedy"]["evals"]:
        assert 0.0 <= e["vlm_free_success_rate"] <= 1.0 and e["vlm_free_vlm_calls_per_episode"] == 0
        assert e["vlm_calls_per_episode"] > 0
    assert "vlm_free_success_rate" not in summaries["rare"]["evals"][0]


def test_replay_buffer_and_learner_are_identical(runs):
    states = {name: _state(d) for name, d in runs.items()}
    ref = states["rare"]
    for name in ("often", "often_greedy"):
        loss, ref_loss = states[name]["learner"]["loss"], ref["learner"]["loss"]
        assert loss.keys() == ref_loss.keys()
        for k in ref_loss:
            assert torch.equal(loss[k], ref_loss[k]), (name, k)
        assert states[name]["learner"]["space"] == ref["learner"]["space"], name
        assert states[name]["rng"]["torch"].equal(ref["rng"]["torch"]), name
    from sarl_torchrl.data import make_replay_buffer
    from sarl_torchrl.data.replay import load_buffer_state

    buffers = {}
    for name, state in states.items():
        rb = make_replay_buffer(100, 8)
        load_buffer_state(rb, state["buffer"])
        buffers[name] = rb[: len(rb)]
        assert buffers[name].get(("next", "prompt")).tolist() == state["buffer"]["texts"]["next/prompt"]
    assert len(buffers["rare"]) == int(json.loads((runs["rare"] / "summary.json").read_text())["transitions"])
    for name in ("often", "often_greedy"):
        assert sorted(buffers[name].keys(True, True), key=str) == sorted(buffers["rare"].keys(True, True), key=str)
        assert (buffers[name].exclude(("next", "prompt")) == buffers["rare"].exclude(("next", "prompt"))).all(), name
        assert buffers[name].get(("next", "prompt")).tolist() == buffers["rare"].get(("next", "prompt")).tolist(), name


def test_grow_cache_lets_evaluation_prompts_join_the_cache(tmp_path):
    args = ["train", *TINY, "train.num_episodes=1", "train.learning_starts=1", "eval.eval_every=1", "eval.num_evaluations=2"]
    assert main([*args, f"out={tmp_path / 'kept'}"]) == 0
    assert main([*args, "eval.grow_cache=true", f"out={tmp_path / 'grown'}"]) == 0
    kept, grown = (json.loads((tmp_path / d / "summary.json").read_text()) for d in ("kept", "grown"))
    a, b = ({p for p in s["prompt_cache"] if p} for s in (kept, grown))
    assert a <= b and kept["eval_grow_cache"] is False and grown["eval_grow_cache"] is True


def test_evaluation_workers_leave_training_untouched_with_a_vla_that_draws_at_construction(tmp_path):
    """FlowVLA initialises its networks from the global generator before loading its weights; with
    evaluation workers TorchRL builds one worker stack in the learner's process to read the specs.
    That must happen inside evaluation's saved random streams (it once did not: training diverged
    after the first evaluation)."""
    flow = [a if a != "vla=skill" else "vla=flow" for a in TINY] + [
        "train.num_episodes=2",
        "train.learning_starts=1",
        "eval.eval_every=1",
        "eval.num_evaluations=1",
    ]
    for name, extra in (("one", []), ("two", ["eval.num_workers=2"])):
        assert main(["train", *flow, *extra, f"out={tmp_path / name}"]) == 0
    one, two = (_rows(tmp_path / n / "episodes.csv") for n in ("one", "two"))
    assert one == two and any(r["mode"] == "policy" for r in one)
    a, b = (_state(tmp_path / n)["learner"]["loss"] for n in ("one", "two"))
    assert all(torch.equal(a[k], b[k]) for k in a)


def _audit_script():
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "sarl_decision_audit", Path(__file__).parents[1] / "experiments" / "decision_audit" / "sarl_decision_audit.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("vlm_free, greedy", [(False, False), (True, False), (False, True)])
def test_the_last_evaluation_replays_from_the_checkpoint(runs, vlm_free, greedy):
    """experiments/decision_audit/sarl_decision_audit.py: rebuilt from its checkpoint, a run plays its last
    evaluation pass again, episode for episode (its own check against evals.csv raises otherwise), with the
    oracle's prompt at every decision."""
    audit = _audit_script()
    from sarl_torchrl.recipes.critic_check import loaded_run

    run_dir = runs["often_greedy"]
    with loaded_run(run_dir) as (cfg, run):
        rows = audit.replay_last_evaluation(cfg, run, vlm_free, greedy)
    label = "vlm_free" if vlm_free else ("greedy" if greedy else "primary")
    assert audit.check_against_evals_csv(run_dir, rows, 4, label)
    assert {r["eval_episode"] for r in rows} == {0, 1}
    assert all(r["oracle_prompt"] in ("pick up the red cube", "place it on the green plate") for r in rows)
    if vlm_free:  # every cached prompt is a candidate
        assert all(len(r["candidates"].split(" | ")) > 4 for r in rows)
    rows[-1]["chosen"] = "wave at the camera"  # a replay that differs from the run is refused
    with pytest.raises(RuntimeError, match="replays as"):
        audit.check_against_evals_csv(run_dir, rows, 4, label)


def test_sarl_eval_run_makes_the_runs_last_evaluation_again_and_new_ones(runs, tmp_path, capsys):
    """`sarl eval run=DIR`: with the run's own settings, its last evaluation's rows (every pass) come back as they
    are in evals.csv; new layouts, another seed and greedy acting are an evaluation of the same policy."""
    run_dir = runs["often_greedy"]
    assert main(["eval", f"run={run_dir}", f"out={tmp_path / 'again'}"]) == 0
    last = [r for r in _rows(run_dir / "evals.csv") if r["after_episode"] == "4"]
    assert [r["pass"] for r in last] == ["primary"] * 2 + ["greedy"] * 2 + ["vlm_free"] * 2
    assert _rows(tmp_path / "again" / "evals.csv") == last
    s = json.loads((tmp_path / "again" / "summary.json").read_text())
    run_s = json.loads((run_dir / "summary.json").read_text())
    assert s["command"] == "eval" and s["method"] == "sarl" and s["after_episode"] == 4
    assert s["evals"][0] == run_s["evals"][-1]
    manifest = json.loads((tmp_path / "again" / "run.json").read_text())  # the evaluation's own, naming the run
    assert manifest["command"] == "eval" and manifest["config"]["run"] == str(run_dir)
    assert manifest["config"]["task"] == run_s["task"] and manifest["config"]["sac"] == run_s["config"]["sac"]
    new = ["eval.first_layout=2", "eval.num_evaluations=3", "eval.deterministic=true", "seed=5"]
    assert main(["eval", f"run={run_dir}", *new, f"out={tmp_path / 'new'}"]) == 0
    rows = _rows(tmp_path / "new" / "evals.csv")
    assert [(r["pass"], r["greedy"]) for r in rows] == [("primary", "True")] * 3 + [("vlm_free", "True")] * 3
    assert "layouts 2..4" in json.loads((tmp_path / "new" / "summary.json").read_text())["layouts"]
    assert main(["eval", f"run={run_dir}", "task=SARL-StackTower-v2", f"out={tmp_path / 'bad'}"]) == 2
    assert "not allowed with run=DIR" in capsys.readouterr().err
    assert main(["eval", "eval.vlm_free=true", f"out={tmp_path / 'bad2'}"]) == 2  # a trained run's setting, without one
