"""Run directories: resume only what matches, never overwrite, never execute a file, one writer."""

import csv
import json
import os
import pickle
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from sarl_torchrl.cli import load_config, main
from sarl_torchrl.utils.run_dir import RunDirError, RunLock, load_state, manifest_diff, open_run, save_state

TINY = [
    "vla=skill",
    "task=SARL-PlaceCubeOnPlate-v2",
    "train.learning_starts=1",
    "train.multi_grad_step=2",
    "train.offline_multi_grad_step=1",
    "sac.num_qs=2",
    "sac.batch_size=8",
    "logger.wandb=false",
    "threads=1",
    "video.enabled=false",
    "train.num_episodes=2",
    "eval.eval_every=2",
    "eval.num_evaluations=1",
]


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """One finished tiny SARL run (copied by the tests that damage it)."""
    out = tmp_path_factory.mktemp("finished") / "run"
    assert main(["train", *TINY, f"out={out}"]) == 0
    return out


def _copy(finished, tmp_path) -> Path:
    d = tmp_path / "run"
    shutil.copytree(finished, d)
    return d


def test_a_run_writes_its_manifest(finished):
    m = json.loads((finished / "run.json").read_text())
    assert m["command"] == "train" and m["config"]["train"]["multi_grad_step"] == 2
    assert len(m["digests"]["task_code"]) == 64 and m["wandb_id"]
    import torch

    env = m["environment"]  # recorded, not compared: another machine or library version may resume
    assert env["packages"]["torch"] == torch.__version__ and env["python"].startswith("3.")
    assert env["torch_cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert set(env["cpu_isa_env"]) == set(env["cpu_isa_from_user"]) == {"ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA"}
    other = json.loads(json.dumps(m))
    other["environment"]["packages"]["numpy"] = "0.0"
    assert manifest_diff(other, m) == []


@pytest.mark.skipif(
    os.uname().machine not in ("x86_64", "AMD64") or not __import__("sarl_torchrl")._has_avx2(),
    reason="pins ATen's x86 kernel width only where the CPU reports AVX2",
)
def test_importing_the_package_pins_atens_kernel_width_unless_the_user_chose_one():
    # The widest width the CPU has rounds differently from AVX2 (the shipped grid's): runs pin AVX2.
    code = "import os, sarl_torchrl, torch; print(torch.backends.cpu.get_cpu_capability(), os.environ['ONEDNN_MAX_CPU_ISA'])"
    env = {k: v for k, v in os.environ.items() if k not in ("ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA")}
    pinned = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    chosen = {"ATEN_CPU_CAPABILITY": "default", "ONEDNN_MAX_CPU_ISA": "SSE41"}
    chosen = subprocess.run([sys.executable, "-c", code], env={**env, **chosen}, capture_output=True, text=True, check=True)
    assert pinned.stdout.split() == ["AVX2", "AVX2"] and chosen.stdout.split() == ["DEFAULT", "SSE41"]


def test_resume_with_a_changed_key_is_refused_with_a_diff(finished, tmp_path, capsys):
    d = _copy(finished, tmp_path)
    assert main(["train", *TINY, "train.multi_grad_step=3", "sac.tau=0.01", "resume=true", f"out={d}"]) == 2
    err = capsys.readouterr().err
    assert "train.multi_grad_step: run has 2, now 3" in err and "sac.tau: run has 0.005, now 0.01" in err
    # keys that change nothing a run computes may differ
    assert main(["train", *TINY, "video.enabled=true", "resume=true", f"out={d}"]) == 0


def test_a_manifest_from_before_an_added_key_reads_as_its_old_behaviour(finished):
    m = json.loads((finished / "run.json").read_text())
    old = json.loads(json.dumps(m))
    del old["config"]["outer_policy"]["time_aware"]  # made before outer_policy.time_aware existed
    assert manifest_diff(old, m) == []
    m["config"]["outer_policy"]["time_aware"] = True
    assert manifest_diff(old, m) == ["  outer_policy.time_aware: run has false, now true"]


def test_resume_with_another_vla_checkpoint_is_refused(tmp_path):
    from sarl_torchrl.vla.flow import DEFAULT_CHECKPOINT

    other = tmp_path / "other.safetensors"
    other.write_bytes(Path(DEFAULT_CHECKPOINT).read_bytes() + b"\0")
    out = tmp_path / "run"
    base = ["task=SARL-PlaceCubeOnPlate-v2", f"out={out}"]
    open_run(out, load_config("train", base), "train", resume=False)
    open_run(out, load_config("train", [*base, "resume=true"]), "train", resume=True)  # same: fine
    with pytest.raises(RunDirError, match=r"vla_checkpoint: run has \"[0-9a-f]{64}\", now \"[0-9a-f]{64}\""):
        open_run(out, load_config("train", [*base, f"vla.checkpoint={other}"]), "train", resume=True)


def test_a_task_code_change_shows_in_the_diff():
    a = {"config": {"task": "T"}, "digests": {"task_code": "aa"}}
    b = {"config": {"task": "T", "out": "elsewhere"}, "digests": {"task_code": "bb"}}
    assert manifest_diff(a, b) == ['  task_code: run has "aa", now "bb"']


def test_listed_equivalent_task_code_is_the_same_task_and_nothing_else_is(monkeypatch):
    from sarl_torchrl.envs import task_code

    monkeypatch.setitem(task_code.EQUIVALENT_TASK_CODE, "T", [("c0", "aa"), ("c1", "bb")])
    a = {"config": {"task": "T"}, "digests": {"task_code": "aa"}}
    assert manifest_diff(a, {"config": {"task": "T"}, "digests": {"task_code": "bb"}}) == []
    assert manifest_diff(a, {"config": {"task": "T"}, "digests": {"task_code": "cc"}}) == ['  task_code: run has "aa", now "cc"']
    # the same digests under another task name are not covered by T's list
    other = manifest_diff(
        {"config": {"task": "U"}, "digests": {"task_code": "aa"}}, {"config": {"task": "U"}, "digests": {"task_code": "bb"}}
    )
    assert other == ['  task_code: run has "aa", now "bb"']


def test_every_listed_task_lists_its_current_code_last():
    """A list whose newest entry is not today's code was not updated with the last task edit."""
    from sarl_torchrl.envs.task_code import EQUIVALENT_TASK_CODE
    from sarl_torchrl.utils.run_dir import task_digest

    for task, versions in EQUIVALENT_TASK_CODE.items():
        assert versions[-1][1] == task_digest(task), (
            f"{task}: its code changed since the last listed version: list the new digest if "
            "scripts/task_code_equivalence.py finds the same episodes, else drop the task's list"
        )
        assert len({d for _, d in versions}) == len(versions)


def test_a_directory_that_holds_a_run_is_never_overwritten(finished, tmp_path, capsys):
    d = _copy(finished, tmp_path)
    before = {p.name: p.stat().st_mtime_ns for p in d.iterdir()}
    assert main(["train", *TINY, f"out={d}"]) == 2
    err = capsys.readouterr().err.strip()
    assert "already holds a run" in err and "resume=true" in err and "out=<another directory>" in err
    assert {p.name: p.stat().st_mtime_ns for p in d.iterdir() if p.name != "run.lock"} == {
        k: v for k, v in before.items() if k != "run.lock"
    }


class _Planted:
    def __reduce__(self):
        return (os.system, (f"touch {_Planted.marker}",))


def test_a_planted_pickle_is_refused_not_run(finished, tmp_path, capsys):
    d = _copy(finished, tmp_path)
    _Planted.marker = tmp_path / "pwned"
    (d / "checkpoint" / "state.pt").write_bytes(pickle.dumps({"format": 2, "x": _Planted()}))
    assert main(["train", *TINY, "resume=true", f"out={d}"]) == 2
    assert "cannot be loaded safely" in capsys.readouterr().err
    assert not _Planted.marker.exists()
    import torch

    torch.save({"format": 2, "x": _Planted()}, d / "evil.pt")  # a torch file with a code-running global
    with pytest.raises(RunDirError, match="cannot be loaded safely"):
        load_state(d / "evil.pt")
    assert not _Planted.marker.exists()


def test_a_truncated_checkpoint_is_refused_with_a_clear_message(finished, tmp_path, capsys):
    d = _copy(finished, tmp_path)
    ckpt = d / "checkpoint" / "state.pt"
    ckpt.write_bytes(ckpt.read_bytes()[: ckpt.stat().st_size // 2])
    assert main(["train", *TINY, "resume=true", f"out={d}"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cut short" in err and str(ckpt) in err


def test_save_state_refuses_what_a_safe_load_could_not_read(tmp_path):
    save_state(tmp_path / "ok.pt", {"a": [1, 2.0, "x", None], "t": __import__("torch").zeros(2)})
    assert load_state(tmp_path / "ok.pt")["a"] == [1, 2.0, "x", None]
    with pytest.raises(TypeError, match="safe load refuses"):
        save_state(tmp_path / "bad.pt", {"f": Path("x")})
    assert not (tmp_path / "bad.pt").exists() and not list(tmp_path.glob(".*tmp"))


def test_the_lock_names_its_writer_and_dies_with_it(tmp_path):
    with RunLock(tmp_path):
        assert RunLock.held(tmp_path)
        assert f"pid {os.getpid()}" in (tmp_path / "run.lock").read_text()
        with pytest.raises(RunDirError, match=f"being written by pid {os.getpid()}"):
            RunLock(tmp_path).acquire()
    assert not RunLock.held(tmp_path)
    code = (
        "import sys, time; from sarl_torchrl.utils.run_dir import RunLock; RunLock(sys.argv[1]).acquire(); "
        "print('locked', flush=True); time.sleep(60)"
    )
    proc = subprocess.Popen([sys.executable, "-c", code, str(tmp_path)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "locked"
    assert RunLock.held(tmp_path)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not RunLock.held(tmp_path)  # no stale lock: the kernel dropped it with the process
    RunLock(tmp_path).acquire().release()


def test_summary_and_csv_writes_are_atomic(tmp_path):
    from sarl_torchrl.utils.outputs import write_csv, write_summary

    s = {"command": "train", "task": "t", "method": "m", "seed": 0, "episodes": 0, "evals": [], "final_success_rate": None}
    write_summary(tmp_path, s)
    write_csv(tmp_path / "rows.csv", [{"a": 1}, {"a": 2, "b": "x"}])
    assert json.loads((tmp_path / "summary.json").read_text()) == s
    with open(tmp_path / "rows.csv") as f:
        assert list(csv.DictReader(f)) == [{"a": "1", "b": ""}, {"a": "2", "b": "x"}]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rows.csv", "summary.json"]  # no temporaries left


def test_csv_logs_continue_without_duplicates_after_a_resume(tmp_path):
    from sarl_torchrl.utils.run_logging import trim_csv_logs

    f = tmp_path / "logs" / "exp" / "scalars" / "eval" / "success_rate.csv"
    f.parent.mkdir(parents=True)
    f.write_text("1,0.5\n2,0.5\n3,1.0\n")
    trim_csv_logs(tmp_path / "logs", 2)
    assert f.read_text() == "1,0.5\n2,0.5\n"


@pytest.mark.slow
def test_a_killed_run_resumes_the_same_wandb_run_and_csv_rows(tmp_path):
    args = [
        *[a for a in TINY if not a.startswith(("logger.wandb", "train.num_episodes"))],
        "logger.wandb=true",
        "train.num_episodes=3",
        "train.checkpoint_every=1",
        f"out={tmp_path}",
    ]
    cmd = [sys.executable, "-m", "sarl_torchrl.cli", "train", *args]
    env = {**os.environ, "SARL_KILL_AT": "checkpoint_write:3"}  # episode 3 is logged, its checkpoint not written
    killed = subprocess.run(cmd, env=env, capture_output=True)
    assert killed.returncode == -signal.SIGKILL and not (tmp_path / "summary.json").exists()
    subprocess.run([*cmd, "resume=true"], check=True, capture_output=True)
    run_id = json.loads((tmp_path / "run.json").read_text())["wandb_id"]
    runs = sorted(p.name for p in (tmp_path / "wandb").glob("offline-run-*"))
    assert len(runs) == 2 and all(r.endswith(run_id) for r in runs)
    for f in (tmp_path / "logs").glob("*/scalars/*.csv"):
        steps = [int(line.split(",")[0]) for line in f.read_text().splitlines()]
        assert steps == sorted(set(steps)), f  # each episode once, in order


def test_eval_and_oracle_never_overwrite_a_result(tmp_path, capsys):
    for command, extra in (("eval", ["vla=skill", "method=zero_shot"]), ("oracle", [])):
        out = tmp_path / command
        args = [command, *extra, "task=SARL-PlaceCubeOnPlate-v2", "eval.num_evaluations=1", f"out={out}"]
        assert main(args) == 0
        first = (out / "summary.json").read_bytes()
        assert main(args) == 2
        assert "already holds a run" in capsys.readouterr().err
        assert (out / "summary.json").read_bytes() == first
