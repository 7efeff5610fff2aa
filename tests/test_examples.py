"""examples/: each script runs for a few episodes as a researcher would run it, and a task written
outside the package trains and evaluates through the CLI with nothing but ``env.imports``."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _run(args, cwd):
    out = subprocess.run([sys.executable, *args], cwd=cwd, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout


def test_sarl_minimal_learns_from_torchrl_parts(tmp_path):
    out = _run([str(EXAMPLES / "sarl_minimal.py"), "--episodes", "3", "--warmup", "1", "--utd", "2", "--evals", "1"], tmp_path)
    assert "done: 3 episodes, 6 decisions, 6 transitions" in out, out
    assert "eval: " in out and "/1 layouts solved" in out, out


def test_dsrl_with_stock_sac(tmp_path):
    out = _run([str(EXAMPLES / "dsrl_stock_sac.py"), "--episodes", "2", "--warmup", "1", "--utd", "2", "--evals", "1"], tmp_path)
    assert "done: 2 episodes" in out and "/1 layouts solved" in out, out


def test_a_task_module_outside_the_package_trains_and_evaluates(tmp_path):
    """The user's file, copied to a directory of theirs: no yaml, no edit to sarl_torchrl, no high_level_step."""
    task_file = tmp_path / "my_tasks" / "yellow_cube.py"
    task_file.parent.mkdir()
    shutil.copy(EXAMPLES / "custom_task.py", task_file)
    task = [f"env.imports=[{task_file}]", "task=MyYellowCubeOnBluePlate-v1"]
    sarl = [sys.executable, "-m", "sarl_torchrl.cli"]
    _run(
        [
            "-m",
            "sarl_torchrl.cli",
            "train",
            *task,
            "train.num_episodes=2",
            "train.learning_starts=1",
            "train.multi_grad_step=2",  # the task plugs in; the learner's scale is not what is tested
            "sac.num_qs=2",
            "sac.batch_size=8",
            "eval.num_evaluations=1",
            "logger.wandb=false",
            "video.enabled=false",
            f"out={tmp_path / 'train'}",
        ],
        tmp_path,
    )
    _run(
        [
            "-m",
            "sarl_torchrl.cli",
            "eval",
            *task,
            "method=prompt_oracle",
            "eval.num_evaluations=2",
            "video.enabled=false",
            f"out={tmp_path / 'oracle'}",
        ],
        tmp_path,
    )
    _run(["-m", "sarl_torchrl.cli", "oracle", *task, "eval.num_evaluations=2", f"out={tmp_path / 'scripted'}"], tmp_path)
    train = json.loads((tmp_path / "train" / "summary.json").read_text())
    oracle = json.loads((tmp_path / "oracle" / "summary.json").read_text())
    assert train["task"] == "MyYellowCubeOnBluePlate-v1" and train["episodes"] == 2 and train["high_level_step"] == 60
    assert train["candidate_diagnostic"] is not None  # its prompt_oracle feeds SARL's diagnostic
    assert oracle["prompt_sequence_example"] == "pick up the yellow cube | place it on the blue plate"
    scripted = json.loads((tmp_path / "scripted" / "summary.json").read_text())  # its oracle_plan, by sarl oracle
    assert scripted["task"] == "MyYellowCubeOnBluePlate-v1" and scripted["final_success_rate"] == 1.0
    # Without env.imports the task is unknown, in one line.
    bad = subprocess.run(
        [*sarl, "eval", "task=MyYellowCubeOnBluePlate-v1", f"out={tmp_path / 'x'}"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=300,
    )
    assert bad.returncode == 2 and bad.stderr.strip().count("\n") == 0 and "MyYellowCubeOnBluePlate-v1" in bad.stderr


def test_a_stock_maniskill_task_names_what_the_vla_lacks(tmp_path):
    bad = subprocess.run(
        [
            sys.executable,
            "-m",
            "sarl_torchrl.cli",
            "eval",
            "method=zero_shot",
            "task=PickCube-v1",
            "outer_policy.high_level_step=20",
            f"out={tmp_path / 'x'}",
        ],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=300,
    )
    assert bad.returncode == 2, bad.stderr[-2000:]
    last = bad.stderr.strip().splitlines()[-1]
    assert "object rows" in last and "PickCube-v1" in last and "Traceback" not in bad.stderr
