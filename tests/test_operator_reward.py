"""transforms/operator_reward.py: env.reward_mode=operator takes success and reward from a person's label files,
waits for them, and a run stopped while waiting resumes and reads the labels already given."""

import csv
import json
import signal
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from sarl_torchrl.transforms.operator_reward import OperatorReward, read_label, write_label
from tests.servers import free_port, sarl_server

ROOT = Path(__file__).resolve().parents[1]


def _next(done: bool, episode: int = 4):
    return TensorDict(
        {
            "reward": torch.tensor([0.7]),
            "done": torch.tensor([done]),
            "success": torch.tensor([True]),
            "episode_index": torch.tensor([episode]),
            "stages": {"picked": torch.tensor([False]), "placed": torch.tensor([True])},
        },
        [],
    )


def test_the_label_sets_reward_success_and_stages_and_only_at_the_end(tmp_path):
    t = OperatorReward(tmp_path / "labels", ("picked", "placed"), poll_s=0.01)
    mid = t._step(TensorDict({}, []), _next(False))
    assert float(mid["reward"]) == 0.0 and bool(mid["success"])  # the simulator's 0.7 is not a reward here
    threading.Timer(0.3, write_label, (tmp_path / "labels", 4, False, {"picked": True})).start()
    end = t._step(TensorDict({}, []), _next(True))
    assert json.loads((tmp_path / "labels" / "pending.json").read_text())["episode"] == 4
    assert float(end["reward"]) == 0.0 and not bool(end["success"])  # the person said failure; the sim said success
    assert bool(end["stages", "picked"]) and bool(end["stages", "placed"]) and t.waited_s > 0.2
    write_label(tmp_path / "labels", 5, True)
    assert float(t._step(TensorDict({}, []), _next(True, 5))["reward"]) == 1.0
    with pytest.raises(TimeoutError, match="episode 6"):
        OperatorReward(tmp_path / "labels", poll_s=0.01, timeout_s=0.05)._step(TensorDict({}, []), _next(True, 6))
    (tmp_path / "bad.json").write_text('{"success": "yes"}')
    with pytest.raises(ValueError, match="success"):
        read_label(tmp_path / "bad.json")


def _train(out, *extra):
    args = ["task=SARL-PlaceCubeOnPlate-v2", "vla=skill", "env.reward_mode=operator", "train.num_episodes=2"]
    args += ["train.learning_starts=2", "train.multi_grad_step=1", "train.offline_multi_grad_step=1", "sac.num_qs=2"]
    args += ["sac.batch_size=4", "eval.eval_every=2", "eval.num_evaluations=1", "train.checkpoint_every=1"]
    args += ["logger.wandb=false", "video.enabled=false", "threads=1", f"out={out}", *extra]
    return subprocess.Popen(
        [sys.executable, "-m", "sarl_torchrl.cli", "train", *args], cwd=ROOT, stderr=subprocess.PIPE, text=True
    )


def _pending(labels: Path, episode: int, proc, timeout=240) -> None:
    t0 = time.time()
    while time.time() - t0 < timeout:
        p = labels / "pending.json"
        if p.exists() and json.loads(p.read_text())["episode"] == episode:
            return
        if proc.poll() is not None:
            raise AssertionError(
                f"the run exited ({proc.returncode}) before asking about episode {episode}: {proc.stderr.read()[-1500:]}"
            )
        time.sleep(0.2)
    raise AssertionError(f"no label request for episode {episode}")


def _post(base, path, data):
    req = urllib.request.Request(base + path, data=json.dumps(data).encode(), headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=60) as r:
        return json.loads(r.read())


def _state(base):
    with urllib.request.urlopen(base + "/api/state", timeout=60) as r:
        return json.loads(r.read())


def test_a_run_waits_for_the_consoles_labels_and_resumes_after_a_stop_while_waiting(tmp_path):
    """The person labels through `sarl console run=DIR` (a real server process watching the run's files)."""
    out, labels = tmp_path / "run", tmp_path / "run" / "labels"
    proc = _train(out)
    _pending(labels, 0, proc)
    port = free_port()
    with sarl_server("console", port, tmp_path / "console", b"ok", f"run={out}"):
        base = f"http://127.0.0.1:{port}"
        s = _state(base)
        assert s["mode"] == "watch" and s["pending"]["episode"] == 0 and s["reward_mode"] == "operator"
        assert s["decisions"] and all(c["q"] is None for c in s["decisions"][0]["candidates"])  # warm-up: uniform, no Q
        assert s["decisions"][0]["chosen"] in [c["prompt"] for c in s["decisions"][0]["candidates"]]
        assert _post(base, "/api/label", {"success": True})["pending"] is None
        _pending(labels, 1, proc)
        time.sleep(0.5)
        assert proc.poll() is None  # waiting, not finished
        proc.send_signal(signal.SIGINT)
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)  # a second one stops at once; the checkpoint after episode 0 stays
        assert proc.wait(timeout=120) == 130
        (labels / "pending.json").unlink()  # the stopped run's request: the resumed run must ask again
        proc = _train(out, "resume=true")
        _pending(labels, 1, proc)
        assert _state(base)["pending"]["episode"] == 1
        _post(base, "/api/label", {"success": False})
        assert proc.wait(timeout=240) == 0, proc.stderr.read()[-1500:]
        s = _state(base)
        assert [e["success"] for e in s["episodes"]] == [True, False] and s["evals"]
    with open(out / "episodes.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["success"] for r in rows] == ["True", "False"]  # the person's labels, not the simulator's
    assert [float(r["return"]) for r in rows] == [1.0, 0.0]
    s = json.loads((out / "summary.json").read_text())
    assert s["resumed"] and s["config"]["env"]["reward_mode"] == "operator"


def test_pause_holds_a_run_before_its_next_decision(tmp_path):
    from sarl_torchrl.utils.operator_files import set_paused, wait_while_paused

    set_paused(tmp_path, True)
    threading.Timer(0.3, set_paused, (tmp_path, False)).start()
    assert wait_while_paused(tmp_path, poll_s=0.01) >= 0.25 and not (tmp_path / "pause").exists()
