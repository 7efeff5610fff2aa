"""experiments/stack_tower/stack_tower_census.py: failures per layout and first deviation from the oracle's plan."""

import importlib.util
from pathlib import Path

import pytest

_spec = importlib.util.spec_from_file_location("stack_tower_census", Path(__file__).parent / "stack_tower_census.py")
stc = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(stc)

G, R, B, OG = stc.ORACLE


def _run(d: Path, episodes):
    d.mkdir(parents=True)
    lines = ["after_episode,eval_episode,success,prompts,pass"]
    lines += [f"50,{i},False,{G},primary" for i in range(len(episodes))]  # an earlier evaluation: ignored
    lines += [f"100,{i},{ok},{' | '.join(p)},primary" for i, (ok, p) in enumerate(episodes)]
    lines += [f"100,{i},False,{G},vlm_free" for i in range(len(episodes))]  # another pass: ignored
    (d / "evals.csv").write_text("\n".join(lines) + "\n")


def test_counts_first_deviation_and_layouts(tmp_path):
    _run(tmp_path / "a", [(True, [G, R, B, OG]), (False, [B, R]), (False, [G, R, G, R, G, R])])
    _run(tmp_path / "b", [(False, [G, R, B, OG, B, OG]), (False, [G, R, B]), (True, [G, R, B, OG])])
    got = stc.census([tmp_path / "a", tmp_path / "b"])
    assert got["episodes"] == 6 and got["failures"] == 4
    assert got["failures_per_layout"] == {"0": "1 of 2", "1": "2 of 2", "2": "1 of 2"}
    assert got["first_deviation"] == {"decision 1": 1, "decision 3": 1, "oracle's four sent": 1, "decision 4": 1}
    assert got["sent_at_first_deviation"] == {"1": {B: 1}, "3": {G: 1}, "4": {"(no decision left)": 1}}


def test_refuses_a_run_without_primary_rows(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "evals.csv").write_text("after_episode,eval_episode,success,prompts,pass\n")
    with pytest.raises(SystemExit, match="no primary evaluation rows"):
        stc.census([tmp_path / "a"])
