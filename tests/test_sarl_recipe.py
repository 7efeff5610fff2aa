"""`sarl train`: a few episodes end to end, the outputs, VLM calls outside updates, kill + resume."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from sarl_torchrl.cli import main

TINY = ["vla=skill", "task=SARL-PlaceCubeOnPlate-v1", "train.learning_starts=2", "train.multi_grad_step=2",
        "train.offline_multi_grad_step=1", "sac.num_qs=2", "sac.batch_size=8", "logger.wandb=false", "threads=1"]


def test_recipe_runs_a_few_episodes_and_writes_its_outputs(tmp_path):
    rc = main(["train", *TINY, "train.num_episodes=4", "eval.eval_every=2", "eval.num_evaluations=1", f"out={tmp_path}"])
    assert rc == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert {"command", "task", "method", "seed", "episodes", "evals", "final_success_rate"} <= set(s)
    assert s["command"] == "train" and s["method"] == "sarl" and s["episodes"] == 4
    assert [e["episode"] for e in s["evals"]] == [2, 4] and all(e["num_evaluations"] == 1 for e in s["evals"])
    assert s["vlm_calls"]["in_td_updates"] == 0 and s["vlm_calls"]["total"] > 0
    # 2 random episodes -> offline steps for their transitions, then 2 per new transition
    rows = [json.loads(json.dumps(r)) for r in _csv(tmp_path / "episodes.csv")]
    decisions = [int(r["decisions"]) for r in rows]
    assert s["transitions"] == sum(decisions)
    assert s["grad_steps"] == 1 * sum(decisions[:2]) + 2 * sum(decisions[2:])
    assert [r["mode"] for r in rows] == ["random", "random", "policy", "policy"]
    diag = s["candidate_diagnostic"]
    assert 0.0 <= diag["oracle_prompt_in_candidates"] <= 1.0 and sum(diag["decisions"]) == sum(decisions)
    cached = [p for p in s["prompt_cache"] if p]
    assert len(cached) == len(set(cached)) > 0
    assert s["gamma"] == pytest.approx(1 - 1 / s["decision_horizon"]) and s["decision_horizon"] == -(-s["horizon"] // s["high_level_step"])
    for f in ("curve.png", "video.mp4", "evals.csv", "checkpoint/state.pt"):
        assert (tmp_path / f).exists(), f


def test_demos_seed_the_buffer_and_the_cache(tmp_path):
    rc = main(["train", *TINY, "train.num_episodes=0", "train.human_demos=1", "train.learning_starts=0",
               "eval.eval_every=1", "eval.num_evaluations=1", "video.enabled=false", f"out={tmp_path}"])
    assert rc == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["demo_successes"] == [True]  # SkillVLA executes the operator's prompts
    assert {"pick up the red cube", "place it on the green plate"} <= set(s["prompt_cache"])
    assert s["transitions"] >= 2


def test_unknown_method_and_bad_keys_are_errors(tmp_path, capsys):
    assert main(["train", *TINY, "method=ppo", f"out={tmp_path}"]) == 2  # configs/method/ has no ppo.yaml
    assert "method" in capsys.readouterr().err
    assert main(["train", *TINY, "outer_policy.action_dim=5", f"out={tmp_path}"]) == 2
    assert "outer_policy.action_dim" in capsys.readouterr().err


def test_greedy_evaluations_leave_training_unchanged(tmp_path):
    args = ["train", *TINY, "train.num_episodes=4", "eval.eval_every=2", "eval.num_evaluations=2", "video.enabled=false"]
    assert main([*args, f"out={tmp_path / 'plain'}"]) == 0
    assert main([*args, "eval.greedy_also=true", f"out={tmp_path / 'greedy'}"]) == 0
    a, b = (json.loads((tmp_path / d / "summary.json").read_text()) for d in ("plain", "greedy"))
    assert [e["success_rate"] for e in a["evals"]] == [e["success_rate"] for e in b["evals"]]
    assert all("greedy_success_rate" in e for e in b["evals"]) and not any("greedy_success_rate" in e for e in a["evals"])
    assert a["transitions"] == b["transitions"] and a["prompt_cache"] == b["prompt_cache"]
    assert [r["prompts"] for r in _csv(tmp_path / "plain" / "episodes.csv")] == [r["prompts"] for r in _csv(tmp_path / "greedy" / "episodes.csv")]
    assert b["vlm_calls"]["total"] > a["vlm_calls"]["total"]  # the greedy pass's calls are counted


@pytest.mark.slow
def test_killed_run_resumes_to_the_same_buffer_and_cache(tmp_path):
    args = [*TINY, "train.num_episodes=6", "train.checkpoint_every=2", "eval.eval_every=3", "eval.num_evaluations=1",
            "video.enabled=false"]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "sarl_torchrl.cli", "train", *args]
    full = tmp_path / "full"
    subprocess.run([*cmd, f"out={full}"], check=True, env=env, capture_output=True)
    cut = tmp_path / "cut"
    proc = subprocess.Popen([*cmd, f"out={cut}"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    while not (cut / "checkpoint" / "state.pt").exists():
        assert proc.poll() is None, "run ended before its first checkpoint"
        assert time.time() < deadline
        time.sleep(0.2)
    time.sleep(1.0)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (cut / "summary.json").exists(), "the run finished before it was killed"
    subprocess.run([*cmd, f"out={cut}", "resume=true"], check=True, env=env, capture_output=True)
    a, b = (json.loads((d / "summary.json").read_text()) for d in (full, cut))
    assert b["resumed"] is True and a["resumed"] is False
    assert a["transitions"] == b["transitions"] and a["prompt_cache"] == b["prompt_cache"]
    assert a["grad_steps"] == b["grad_steps"] and a["evals"] == b["evals"]
    assert [r["prompts"] for r in _csv(full / "episodes.csv")] == [r["prompts"] for r in _csv(cut / "episodes.csv")]


def _csv(path):
    import csv

    with open(path) as f:
        return list(csv.DictReader(f))
