"""Runs killed with SIGKILL at seeded moments and resumed end exactly like uninterrupted ones.

`scripts/chaos_resume.py` does the work (reference run, kills through `SARL_KILL_AT`, resumes,
comparison); `make test` runs its small version (a SARL run killed once at each of the four
places), `make test-long` the full 5 kills of a SARL and a DSRL run. DSRL's resume equals its
uninterrupted run in tests/test_exits.py as well (stopped inside an evaluation and the offline phase).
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


def test_a_sarl_run_killed_at_each_place_changes_nothing(tmp_path):
    report = _chaos(tmp_path, "--small")
    _check(report, kills=4)
    assert {k["place"] for k in report["runs"][0]["kills"]} == {"episode", "grad_step", "checkpoint_write", "evaluation"}


@pytest.mark.long
def test_five_kills_of_a_sarl_and_a_dsrl_run_change_nothing(tmp_path):
    report = _chaos(tmp_path, "--kills", "5")
    _check(report, kills=5)
    places = {k["place"] for run in report["runs"] for k in run["kills"]}
    assert places == {"episode", "grad_step", "checkpoint_write", "evaluation"}
