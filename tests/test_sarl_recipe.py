"""`sarl train`: a few episodes end to end, the outputs, VLM calls outside updates.

Evaluation isolation (greedy_also, eval_every) is tests/test_eval_isolation.py; kill + resume is
tests/test_chaos_resume.py (both stricter than the tests they replace here).
"""

import json

import pytest
import torch

from sarl_torchrl.cli import load_config, main
from sarl_torchrl.recipes.sarl import make_sarl_run
from sarl_torchrl.utils.run_dir import load_state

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
]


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
    assert s["gamma"] == pytest.approx(1 - 1 / s["decision_horizon"]) and s["decision_horizon"] == -(
        -s["horizon"] // s["high_level_step"]
    )
    for f in ("curve.png", "video.mp4", "evals.csv", "checkpoint/state.pt"):
        assert (tmp_path / f).exists(), f


def test_a_time_aware_run_stores_the_decision_count_and_ends_backups_at_the_cut(tmp_path):
    rc = main(
        [
            "train",
            *TINY,
            "outer_policy.time_aware=true",
            "train.num_episodes=3",
            "eval.eval_every=3",
            "eval.num_evaluations=1",
            "video.enabled=false",
            f"out={tmp_path}",
        ]
    )
    assert rc == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["config"]["outer_policy"]["time_aware"] is True
    stored = load_state(tmp_path / "checkpoint" / "state.pt")["buffer"]["state"]["_storage"]
    n, rows = stored["_len"], stored["_storage"]
    t, t_next = rows["step_count"][:n, 0], rows["next.step_count"][:n, 0]
    assert torch.equal(t_next, t + 1)
    starts = (t == 0).nonzero().flatten().tolist()
    assert len(starts) == 3 and starts[0] == 0  # one episode each, counted from 0
    done = rows["next.done"][:n, 0]
    assert done.sum().item() == 3 and torch.equal(done.nonzero().flatten() + 1, torch.tensor([*starts[1:], n]))
    cut = rows["next.truncated"][:n, 0]
    assert torch.equal(t_next[cut], torch.full_like(t_next[cut], s["decision_horizon"]))
    for aware, cut_key in ((True, "done"), (False, "terminated")):  # the loss's backup ends at the cut only when time-aware
        run = make_sarl_run(
            load_config("train", [*TINY, f"outer_policy.time_aware={str(aware).lower()}", f"out={tmp_path / str(aware)}"])
        )
        loss = run.learner.loss
        assert loss.tensor_keys.terminated == cut_key and ("step_count" in loss.encoder.in_keys) is aware
        run.env.close()


def test_demos_seed_the_buffer_and_the_cache(tmp_path):
    rc = main(
        [
            "train",
            *TINY,
            "train.num_episodes=0",
            "train.human_demos=1",
            "train.learning_starts=0",
            "eval.eval_every=1",
            "eval.num_evaluations=1",
            "video.enabled=false",
            f"out={tmp_path}",
        ]
    )
    assert rc == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["demo_successes"] == [True]  # SkillVLA executes the operator's prompts
    assert {"pick up the red cube", "place it on the green plate"} <= set(s["prompt_cache"])
    assert s["transitions"] >= 2


def test_demos_from_a_file_fill_the_buffer_and_cache_as_the_operator_did(tmp_path):
    """train.demos=DIR: a recorded file (here written from the scripted operator's in-process episodes, the
    first marked failed) gives the buffer the successful episode's transitions, the same prompt texts at
    every slot, and the cache the prompts they use."""
    from sarl_torchrl.data.demo_files import save_demos
    from sarl_torchrl.envs.oracle import prompt_oracle
    from sarl_torchrl.recipes.sarl import ingest_demos

    args = [*TINY, "train.human_demos=2", "video.enabled=false"]
    cfg = load_config("train", [*args, f"out={tmp_path / 'a'}"])
    live = make_sarl_run(cfg)
    assert ingest_demos(cfg, live, prompt_oracle(cfg.task)) == [True, True]
    rows, cache = live.rb[:], list(live.cache)
    live.env.close()
    ends = torch.nonzero(rows["next", "done"].reshape(-1)).flatten().tolist()
    episode_of = [sum(i > e for e in ends) for i in range(rows.shape[0])]
    episodes = [{"success": False}, {"success": True}]  # a failed attempt is recorded, not trained on
    save_demos(tmp_path / "demos", [rows[i] for i in range(rows.shape[0])], episode_of, cache, episodes, task=cfg.task)
    cfg = load_config("train", [*TINY, "train.human_demos=1", f"train.demos={tmp_path / 'demos'}", f"out={tmp_path / 'b'}"])
    loaded = make_sarl_run(cfg)
    assert ingest_demos(cfg, loaded, None) == [True]  # no oracle needed
    again = loaded.rb[:]
    loaded.env.close()
    want = rows[torch.tensor([e == 1 for e in episode_of])]
    assert again.shape == want.shape and set(again.keys(True, True)) == set(rows.keys(True, True))
    for k in want.exclude(("next", "prompt"), "index", "action", "action_mask", ("next", "action_mask")).keys(True, True):
        assert torch.equal(again.get(k), want.get(k)), k
    assert [loaded.cache[int(a)] for a in again["action"]] == [cache[int(a)] for a in want["action"]]
    for key in ("action_mask", ("next", "action_mask")):
        got = [{loaded.cache[j] for j in torch.nonzero(m).flatten().tolist()} for m in again.get(key)]
        assert got == [{cache[j] for j in torch.nonzero(m).flatten().tolist()} for m in want.get(key)], key
    assert again["next", "prompt"] == want["next", "prompt"]
    cfg = load_config("train", [*args, f"train.demos={tmp_path / 'demos'}", f"out={tmp_path / 'c'}"])
    short = make_sarl_run(cfg)
    with pytest.raises(ValueError, match="holds 1 successful episodes"):
        ingest_demos(cfg, short, None)
    short.env.close()
    assert main(["train", *TINY, f"train.demos={tmp_path / 'demos'}", f"out={tmp_path / 'd'}"]) == 2  # human_demos=0


def test_unknown_method_and_bad_keys_are_errors(tmp_path, capsys):
    assert main(["train", *TINY, "method=ppo", f"out={tmp_path}"]) == 2  # configs/method/ has no ppo.yaml
    assert "method" in capsys.readouterr().err
    assert main(["train", *TINY, "outer_policy.action_dim=5", f"out={tmp_path}"]) == 2
    assert "outer_policy.action_dim" in capsys.readouterr().err


def _csv(path):
    import csv

    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("q_head", ["prompt_embedding", "prompt_grounded"])
def test_prompt_reading_heads_train_and_resume_exactly(tmp_path, q_head):
    """outer_policy.q_head=prompt_embedding / prompt_grounded end to end; their prompt table (and
    grounding) is rebuilt from the cache on resume, so a run killed (SIGKILL) mid-learning and
    resumed equals the uninterrupted one."""
    import os
    import subprocess
    import sys

    args = [
        "train",
        *TINY,
        f"outer_policy.q_head={q_head}",
        "train.num_episodes=4",
        "eval.eval_every=4",
        "eval.num_evaluations=1",
        "video.enabled=false",
        "train.checkpoint_every=1",
    ]
    assert main([*args, f"out={tmp_path / 'whole'}"]) == 0
    cmd = [sys.executable, "-m", "sarl_torchrl.cli", *args, f"out={tmp_path / 'split'}"]
    killed = subprocess.run(cmd, env={**os.environ, "SARL_KILL_AT": "grad_step:8"}, capture_output=True)
    assert killed.returncode == -9
    assert main([*args, f"out={tmp_path / 'split'}", "resume=true"]) == 0  # resumed in this process
    whole, split = (json.loads((tmp_path / d / "summary.json").read_text()) for d in ("whole", "split"))
    assert whole["config"]["outer_policy"]["q_head"] == q_head and split["resumed"]
    assert (tmp_path / "whole" / "episodes.csv").read_text() == (tmp_path / "split" / "episodes.csv").read_text()
    assert whole["evals"] == split["evals"] and whole["grad_steps"] == split["grad_steps"] > 8
