"""`sarl compare` on a real Ray cluster and through submitit: a lost worker's run resumes elsewhere, results equal the local pool's.

The Ray cluster is real: a head and two worker nodes started with ``ray start`` on 127.0.0.1 (token
authentication on, with a token made for the test). The mini grid (2 tasks x 2 methods, SARL
checkpointing every episode) runs on it; once a SARL run has written its first checkpoint, the node
running it is killed (SIGKILL to its raylet and every process under it: what a machine dying does),
and the run must be retried on the other node, resume from that checkpoint and finish. The same check
goes through submitit's local executor (the Slurm path without Slurm): the job running a SARL run is
killed and submitted again. Both grids must equal the local pool's, wall-time columns aside.
"""

from __future__ import annotations

import csv
import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest
from servers import ROOT, free_port

pytest.importorskip("ray")
pytest.importorskip("submitit")

TASKS = ["SARL-PlaceCubeOnPlate-v2", "SARL-HammerToPlateThenGrasp-v3"]
METHODS = ["sarl", "zero_shot"]
COMMON = [
    "vla=skill",
    "logger.wandb=false",
    "train.num_episodes=2",
    "train.checkpoint_every=1",
    "eval.eval_every=2",
    "eval.num_evaluations=1",
    "train.learning_starts=1",
    "train.multi_grad_step=2",
    "train.offline_multi_grad_step=1",
    "sac.num_qs=2",
    "sac.batch_size=8",
]
TIMING = {"wall_time_s", "vla_latency_s", "vlm_latency_s", "render_s", "perceive_s", "seconds", "elapsed_s"}


def _compare(out: Path, *launcher: str) -> list[str]:
    return [
        sys.executable,
        "-m",
        "sarl_torchrl.cli",
        "compare",
        f"task=[{','.join(TASKS)}]",
        f"methods=[{','.join(METHODS)}]",
        "seeds=[0]",
        "video_seed=-1",
        "protocol=null",
        "ceiling=null",
        "table_episodes=[2]",
        "common=[" + ",".join(f'"{c}"' for c in COMMON) + "]",
        *launcher,
        f"out={out}",
    ]


def _results(out: Path) -> dict:
    """Every run's rows and final numbers, timings aside."""
    found = {}
    for task in TASKS:
        for method in METHODS:
            d = out / task / method / "seed0"
            rows = {}
            for name in ("episodes.csv", "evals.csv"):
                if (d / name).exists():
                    with open(d / name) as f:
                        rows[name] = [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader(f)]
            s = json.loads((d / "summary.json").read_text())
            found[f"{task}/{method}"] = (rows, s["final_success_rate"], s.get("evals"), s.get("env_steps"))
    return found


class _LocalGrid:
    """The same grid on the local pool, started at once (it runs beside the Ray grid)."""

    def __init__(self, out: Path):
        self.out = out
        self.proc = subprocess.Popen(
            _compare(out, "jobs=2"), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
        self._results = None

    def results(self) -> dict:
        if self._results is None:
            stdout, _ = self.proc.communicate(timeout=600)
            assert self.proc.returncode == 0, stdout[-3000:]
            self._results = _results(self.out)
        return self._results


@pytest.fixture(scope="module")
def local_grid(tmp_path_factory):
    grid = _LocalGrid(tmp_path_factory.mktemp("local"))
    yield grid
    if grid.proc.poll() is None:
        grid.proc.kill()


def _tree(pid: int) -> list[int]:
    """``pid`` and every process under it (from /proc)."""
    children: dict[int, list[int]] = {}
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                ppid = int((p / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError):
                continue
            children.setdefault(ppid, []).append(int(p.name))
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        todo += children.get(p, [])
    return out


def _kill_tree(pid: int) -> None:
    for p in _tree(pid):
        try:
            os.kill(p, signal.SIGKILL)
        except ProcessLookupError:
            pass


def _kill_after_first_checkpoint(proc: subprocess.Popen, out: Path, which: str, timeout: float = 300) -> Path:
    """Wait for a SARL run's first checkpoint, then SIGKILL the process tree ``which`` (``parent``: the
    raylet, i.e. the node; ``pid``: the submitit job) named by the line the launcher wrote in its run.log."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        assert proc.poll() is None, proc.stdout.read()[-3000:]
        for task in TASKS:
            d = out / task / "sarl" / "seed0"
            if (d / "checkpoint" / "state.pt").exists() and not (d / "summary.json").exists():
                line = (d / "run.log").read_text().splitlines()[0]
                words = line.replace("(", " ").replace(")", " ").replace(",", " ").split()
                _kill_tree(int(words[words.index(which) + 1]))
                return d
        time.sleep(0.1)
    raise AssertionError("no SARL run wrote a checkpoint in time")


def _check_resumed_and_equal(proc, out: Path, killed: Path, local_grid: dict) -> None:
    stdout, _ = proc.communicate(timeout=600)
    assert proc.returncode == 0, stdout[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["failures"] == [] and s["missing"] == []
    starts = [line for line in (killed / "run.log").read_text().splitlines() if line.startswith("# sarl compare: started")]
    assert len(starts) == 2, starts  # killed, then started again
    assert json.loads((killed / "summary.json").read_text())["resumed"] is True  # from its checkpoint
    assert "resuming" in (killed / "run.log").read_text().lower()
    assert _results(out) == local_grid.results()


@pytest.fixture(scope="module")
def ray_cluster(tmp_path_factory):
    """A head (no CPUs: runs go to workers) and two 1-CPU worker nodes on 127.0.0.1."""
    token = tmp_path_factory.mktemp("ray") / "ray_token"
    token.write_text(secrets.token_hex(32))
    env = {
        **os.environ,
        "RAY_AUTH_TOKEN_PATH": str(token),
        "RAY_health_check_period_ms": "1000",  # a dead node is noticed in ~3 s, not ~15 s (a busy one is not taken for dead)
        "RAY_health_check_timeout_ms": "1000",
        "RAY_health_check_failure_threshold": "3",
        "RAY_health_check_initial_delay_ms": "0",
        "RAY_USAGE_STATS_ENABLED": "0",
    }
    ray = str(Path(sys.executable).parent / "ray")
    temp = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # short: Ray's unix sockets live under it (a 107-byte path limit)
    port = free_port()
    address = f"127.0.0.1:{port}"
    common = ["--node-ip-address=127.0.0.1", "--disable-usage-stats"]
    try:
        head = [ray, "start", "--head", f"--port={port}", "--num-cpus=0", "--include-dashboard=false", f"--temp-dir={temp}"]
        for _attempt in range(2):  # the head's raylet too must register within Ray's fixed 30 s
            started = subprocess.run([*head, *common], env=env, capture_output=True, text=True)
            if started.returncode == 0:
                break
            subprocess.run([ray, "stop", "--force"], env=env, capture_output=True)
        assert started.returncode == 0, started.stdout[-2000:] + started.stderr[-2000:]
        for _ in range(2):  # one after the other: a raylet must register within Ray's fixed 30 s, and CI's cores are busy
            for _attempt in range(2):
                w = subprocess.run(
                    [ray, "start", f"--address={address}", "--num-cpus=1", *common], env=env, capture_output=True, text=True
                )
                if w.returncode == 0:
                    break
            assert w.returncode == 0, w.stdout[-2000:] + w.stderr[-2000:]
        yield address, env
    finally:
        subprocess.run([ray, "stop", "--force"], env=env, capture_output=True)
        shutil.rmtree(temp, ignore_errors=True)


def test_a_ray_cluster_runs_the_grid_and_a_lost_nodes_run_resumes_on_the_other(ray_cluster, local_grid, slurm_grid, tmp_path):
    address, env = ray_cluster
    grid = _KilledGrid(tmp_path / "ray_grid", "parent", "launcher.name=ray", f"launcher.address={address}", env=env)
    killed = grid.check(local_grid)  # the run's raylet (its node) and every process under it were killed
    log = (killed / "run.log").read_text().splitlines()
    nodes = [line.split("ray node ")[1] for line in log if line.startswith("# sarl compare: started")]
    assert nodes[0] != nodes[1]  # retried on the node that was left


class _KilledGrid:
    """A grid under a launcher, with a thread that kills the process tree ``which`` of its first
    SARL run to checkpoint (started at once: it runs beside the other grids of this module)."""

    def __init__(self, out: Path, which: str, *launcher: str, env=None):
        self.out = out
        self.proc = subprocess.Popen(
            _compare(out, *launcher), cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
        self.killed, self.error = None, None

        def kill():
            try:
                self.killed = _kill_after_first_checkpoint(self.proc, out, which)
            except BaseException as err:  # noqa: BLE001 - reported by check()
                self.error = err

        self.killer = threading.Thread(target=kill, daemon=True)
        self.killer.start()

    def check(self, local_grid) -> Path:
        self.killer.join(timeout=600)
        if self.error is not None:
            raise self.error
        _check_resumed_and_equal(self.proc, self.out, self.killed, local_grid)
        return self.killed


@pytest.fixture(scope="module")
def slurm_grid(tmp_path_factory):
    grid = _KilledGrid(tmp_path_factory.mktemp("slurm") / "grid", "pid", "launcher.name=slurm", "launcher.slurm.executor=local")
    yield grid
    if grid.proc.poll() is None:
        grid.proc.kill()


def test_submitit_runs_the_grid_and_a_killed_jobs_run_is_resubmitted_and_resumes(slurm_grid, local_grid):
    slurm_grid.check(local_grid)  # the submitit job's process (and its training) was killed
    assert (slurm_grid.out / ".submitit").is_dir()
