"""Commands exit when they are done, and stop cleanly when asked (utils/lifecycle.py).

Real processes only: the CLI as a subprocess against real `sarl serve-vla` / `sarl serve-vlm`
processes on 127.0.0.1. A command must exit 0 soon after it writes its summary (it hung in
``OpenPIVLA.__del__`` before the fix); SIGINT during training writes a checkpoint and exits 130,
and ``resume=true`` then ends exactly like an uninterrupted run; the servers stop on SIGTERM.
"""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import torch
from servers import ROOT, free_port, sarl_server

TASK = "SARL-PlaceCubeOnPlate-v2"
EXIT_AFTER_SUMMARY_S = 30


class Command:
    """``sarl <args>`` as a process whose output lines are read as they come, each with its time."""

    def __init__(self, *args: str, new_session: bool = False, env: dict | None = None):
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sarl_torchrl.cli", *args],
            cwd=ROOT,
            text=True,
            env=None if env is None else {**os.environ, **env},
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            start_new_session=new_session,
        )
        self.lines: list[tuple[float, str]] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        buf = ""
        while True:
            ch = self.proc.stdout.read(1)
            if not ch:
                break
            if ch in "\r\n":  # tqdm redraws with \r: each redraw is a line here
                if buf:
                    self.lines.append((time.monotonic(), buf))
                buf = ""
            else:
                buf += ch
        if buf:
            self.lines.append((time.monotonic(), buf))

    def wait_for(self, pattern: str, timeout: float) -> float:
        """The time the first line matching ``pattern`` came out."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for t, line in list(self.lines):
                if re.search(pattern, line):
                    return t
            if self.proc.poll() is not None and not self._reader.is_alive():
                break
            time.sleep(0.05)
        raise AssertionError(f"no line matching {pattern!r} (exit {self.proc.poll()}): {self.text()[-3000:]}")

    def exit_within(self, seconds: float) -> int:
        try:
            rc = self.proc.wait(timeout=seconds)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            raise AssertionError(f"still running {seconds} s later: {self.text()[-2000:]}") from None
        self._reader.join(timeout=5)
        return rc

    def text(self) -> str:
        return "\n".join(line for _, line in self.lines)


def _exits_after_summary(cmd: Command, out: Path) -> None:
    wrote = cmd.wait_for(rf"wrote {re.escape(str(out))}/summary\.json", timeout=600)
    rc = cmd.exit_within(EXIT_AFTER_SUMMARY_S)
    assert rc == 0, cmd.text()[-3000:]
    assert time.monotonic() - wrote < EXIT_AFTER_SUMMARY_S


def test_eval_over_openpi_exits_after_its_summary(tmp_path):
    port = free_port()
    with sarl_server("serve-vla", port, tmp_path / "server", b"OK\n"):
        out = tmp_path / "eval"
        cmd = Command(
            "eval",
            "method=prompt_oracle",
            f"task={TASK}",
            "eval.num_evaluations=1",
            "seed=3",
            "vla=openpi",
            f"vla.port={port}",
            f"out={out}",
        )
        _exits_after_summary(cmd, out)
    assert json.loads((out / "summary.json").read_text())["final_success_rate"] is not None


def test_train_over_openpi_and_chat_exits_after_its_summary(tmp_path):
    """SARL with the VLA behind serve-vla and the VLM behind serve-vlm (ImageVLM over HTTP)."""
    vla_port, vlm_port = free_port(), free_port()
    with (
        sarl_server("serve-vla", vla_port, tmp_path / "vla", b"OK\n"),
        sarl_server("serve-vlm", vlm_port, tmp_path / "vlm", b"ok"),
    ):
        out = tmp_path / "train"
        cmd = Command(
            "train",
            "method=sarl",
            f"task={TASK}",
            "seed=0",
            "vla=openpi",
            f"vla.port={vla_port}",
            "vlm=chat",
            f"vlm.base_url=http://127.0.0.1:{vlm_port}/v1",
            "vlm.api_key_env=null",
            "train.num_episodes=2",
            "train.learning_starts=1",
            "train.multi_grad_step=1",
            "train.offline_multi_grad_step=1",
            "sac.num_qs=2",
            "sac.batch_size=4",
            "eval.eval_every=2",
            "eval.num_evaluations=1",
            "logger.wandb=false",
            "video.enabled=false",
            "threads=1",
            f"out={out}",
        )
        _exits_after_summary(cmd, out)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["episodes"] == 2 and summary["vlm_calls"]["training"] > 0


def _rows(path: Path) -> list[dict]:
    with open(path) as f:
        return list(csv.DictReader(f))


# DSRL: its offline phase (8 steps per transition: more than one block of STOP_CHECK_STEPS) and 4
# updates per transition give a signal places to land.
STOP_RUN = [
    "method=dsrl",
    f"task={TASK}",
    "seed=1",
    "vla=flow",
    "train.num_episodes=3",
    "train.learning_starts=1",
    "train.multi_grad_step=4",
    "train.offline_multi_grad_step=8",
    "sac.num_qs=2",
    "sac.batch_size=16",
    "train.checkpoint_every=100",
    "eval.eval_every=2",
    "eval.num_evaluations=1",
    "logger.wandb=false",
    "video.enabled=false",
    "threads=1",
]
WALL = ("wall_time_s",)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("stop") / "reference"
    whole = Command("train", *STOP_RUN, f"out={out}")
    assert whole.exit_within(600) == 0, whole.text()[-3000:]
    return out


def _stopped_then_resumed_equals(reference: Path, run: Path, cmd: Command, sent: float) -> dict:
    """Asserts the stop (exit 130 within 20 s of the signal) and the resume; returns the progress
    the stop's checkpoint held."""
    rc = cmd.exit_within(20)
    assert rc == 130, cmd.text()[-3000:]
    assert time.monotonic() - sent < 20
    assert "the same command with resume=true continues" in cmd.text()
    progress = torch.load(run / "checkpoint" / "state.pt", weights_only=True)["progress"]
    assert 1 <= progress["episode"] < 3 and not (run / "summary.json").exists()
    again = Command("train", *STOP_RUN, f"out={run}", "resume=true")
    assert again.exit_within(600) == 0, again.text()[-3000:]
    a, b = _rows(reference / "episodes.csv"), _rows(run / "episodes.csv")
    assert [{k: v for k, v in r.items() if k not in WALL} for r in a] == [
        {k: v for k, v in r.items() if k not in WALL} for r in b
    ]
    assert _rows(reference / "evals.csv") == _rows(run / "evals.csv")
    sa, sb = (json.loads((d / "summary.json").read_text()) for d in (reference, run))
    assert sa["evals"] == sb["evals"] and sa["grad_steps"] == sb["grad_steps"] and sb["resumed"]
    return progress


@pytest.mark.parametrize("place", ["evaluation:3", "grad_step:20"])
def test_a_stop_inside_an_evaluation_or_the_offline_phase_resumes_exactly(reference, tmp_path, place):
    """SIGINT at an exact place (a failpoint sends it): mid-evaluation (the pass is abandoned and
    made again at resume) or inside the offline update phase (resumed at the step it reached)."""
    run = tmp_path / "stopped"
    cmd = Command("train", *STOP_RUN, f"out={run}", env={"SARL_KILL_AT": f"{place}:INT"})
    progress = _stopped_then_resumed_equals(reference, run, cmd, cmd.wait_for("SIGINT received", timeout=300))
    if place.startswith("grad_step"):
        assert not progress["offline_done"] and 0 < progress["offline_steps"]
    else:
        assert progress["evals"] == [] and progress["episode"] == 2  # the abandoned evaluation, due after episode 2


def test_servers_stop_on_sigterm(tmp_path):
    for command, healthy in (("serve-vla", b"OK\n"), ("serve-vlm", b"ok")):
        port = free_port()
        with sarl_server(command, port, tmp_path / command, healthy, stop=signal.SIGTERM) as proc:
            pass
        assert proc.returncode == 0, command
        assert (tmp_path / command / "summary.json").exists(), command


def test_ctrl_c_stops_a_compare_its_run_checkpoints_and_the_same_command_ends_it_as_if_uninterrupted(reference, tmp_path):
    """Ctrl-C as a terminal sends it (SIGINT to the compare's process group) while a run trains: no
    new run starts, the running one checkpoints, the compare exits 130 within 30 s; the same
    command then resumes the run, which ends exactly as the uninterrupted reference."""
    grid = tmp_path / "grid"
    args = [
        "compare",
        "protocol=null",  # the reference run's settings only (no +experiment)
        f"task={TASK}",
        "methods=[dsrl]",
        "seeds=[1]",
        "jobs=1",
        "video_seed=-1",
        "ceiling=null",
        "num_episodes=3",
        f"out={grid}",
        "common=[" + ",".join(f"'{o}'" for o in STOP_RUN[3:]) + "]",
    ]  # the reference's settings
    cmd = Command(*args, new_session=True)
    run = grid / TASK / "dsrl" / "seed1"
    deadline = time.monotonic() + 300
    while "| 1/3 " not in ((run / "run.log").read_text() if (run / "run.log").exists() else ""):
        assert time.monotonic() < deadline and cmd.proc.poll() is None, cmd.text()[-2000:]
        time.sleep(0.2)
    os.killpg(cmd.proc.pid, signal.SIGINT)  # Ctrl-C reaches the compare's group; it passes one SIGINT to its run
    assert cmd.exit_within(30) == 130, cmd.text()[-2000:]
    assert "the same command continues the grid" in cmd.text()
    assert (run / "checkpoint" / "state.pt").exists() and not (run / "summary.json").exists()
    again = Command(*args)
    assert again.exit_within(600) == 0, again.text()[-2000:]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["resumed"] and summary["episodes"] == 3
    a, b = _rows(reference / "episodes.csv"), _rows(run / "episodes.csv")
    assert [{k: v for k, v in r.items() if k not in WALL} for r in a] == [
        {k: v for k, v in r.items() if k not in WALL} for r in b
    ]
    assert _rows(reference / "evals.csv") == _rows(run / "evals.csv")
