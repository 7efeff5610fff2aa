"""experiments/decision_audit/sarl_decision_audit.py: how a failed evaluation episode is charged to one cause.

(Its replay of a run's last evaluation from the checkpoint is checked by tests/test_eval_isolation.py, which
imports the script from here.)
"""

import importlib.util
from pathlib import Path

_spec = importlib.util.spec_from_file_location("sarl_decision_audit", Path(__file__).parent / "sarl_decision_audit.py")
audit = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(audit)


def test_a_failed_episode_is_charged_to_its_first_stuck_decision():
    d = dict(oracle_offered=True, chose_oracle=True, advanced=True, success=False)
    rows = [
        {**d, "eval_episode": 0, "advanced": True},
        {**d, "eval_episode": 0, "oracle_offered": False, "chose_oracle": False, "advanced": False},
        {**d, "eval_episode": 0, "chose_oracle": True, "advanced": False},
        {**d, "eval_episode": 1, "chose_oracle": False, "advanced": False},
        {**d, "eval_episode": 2, "advanced": False},
        {**d, "eval_episode": 3},
        {**d, "eval_episode": 3},
        {**d, "eval_episode": 4, "advanced": False},
        {**d, "eval_episode": 4, "success": True},
    ]
    assert audit.charge(rows) == {
        0: "not offered",
        1: "offered, not chosen",
        2: "chosen, VLA failed",
        3: "every decision advanced",
    }
