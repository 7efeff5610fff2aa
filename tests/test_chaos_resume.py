"""Runs killed with SIGKILL at seeded moments and resumed end exactly like uninterrupted ones.

`scripts/chaos_resume.py` does the work (reference run, kills through `SARL_KILL_AT`, resumes,
comparison); the fast suite runs its 2-kill SARL version, the slow one the full 5 kills of a
SARL and a DSRL run.
"""

import json
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).parents[1] / "scripts" / "chaos_resume.py"


def _chaos(out: Path, *args: str) -> dict:
    proc = subprocess.run([sys.executable, str(SCRIPT), "--out", str(out), *args], capture_output=True, text=True)
    report = json.loads((out / "chaos_report.json").read_text()) if (out / "chaos_report.json").exists() else None
    assert proc.returncode == 0 and report is not None, proc.stdout + proc.stderr
    return report


def _check(report: dict, kills: int) -> None:
    assert report["ok"]
    for run in report["runs"]:
        assert len(run["kills"]) == kills and all(k["killed"] for k in run["kills"])
        assert all(run["equal"].values()), run["equal"]
        assert set(run["equal"]) == {
            "summary",
            "evaluation_curve",
            "episodes_csv",
            "evals_csv",
            "replay_buffer",
            "learner_parameters",
            "prompt_cache",
        }


def test_two_kills_of_a_sarl_run_change_nothing(tmp_path):
    _check(_chaos(tmp_path, "--small"), kills=2)


@pytest.mark.slow
def test_five_kills_of_a_sarl_and_a_dsrl_run_change_nothing(tmp_path):
    report = _chaos(tmp_path, "--kills", "5")
    _check(report, kills=5)
    places = {k["place"] for run in report["runs"] for k in run["kills"]}
    assert places == {"episode", "grad_step", "checkpoint_write", "evaluation"}
