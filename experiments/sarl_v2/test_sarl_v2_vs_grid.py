"""experiments/sarl_v2/sarl_v2_vs_grid.py: a `sarl_v2_runs.sh` variant against the grid's SARL runs of the same seeds."""

import importlib.util
import json
from pathlib import Path

import pytest

_spec = importlib.util.spec_from_file_location("sarl_v2_vs_grid", Path(__file__).parent / "sarl_v2_vs_grid.py")
vs = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(vs)


def _run(d: Path, rates, train, checkpoint="abc", config=None):
    d.mkdir(parents=True)
    if config is not None:  # a run.json as `sarl train` writes it (the part the comparison reads)
        (d / "run.json").write_text(json.dumps({"command": "train", "config": config, "digests": {}}))
    evals = [{"episode": 25 * (i + 1), "success_rate": r} for i, r in enumerate(rates)]
    (d / "summary.json").write_text(json.dumps({"evals": evals, "vla_checkpoint": checkpoint}))
    (d / "episodes.csv").write_text("episode,success\n" + "".join(f"{i + 1},{s}\n" for i, s in enumerate(train)))


def test_same_seeds_all_seeds_and_training_successes(tmp_path):
    var, grid = tmp_path / "var", tmp_path / "grid"
    _run(var / "T" / "seed1", [0.5, 1.0], [True, True, False])
    _run(grid / "T" / "sarl" / "seed0", [0.0, 0.2], [False, False, False])
    _run(grid / "T" / "sarl" / "seed1", [0.1, 0.6], [False, True, False])
    md = vs.main(var, grid)
    got = json.loads((var / "vs_grid.json").read_text())["tasks"]["T"]
    assert got["seeds"] == [1]
    assert got["variant"]["mean"] == {"25": 0.5, "50": 1.0} and got["variant"]["train_successes"] == 2
    assert got["grid_same_seeds"]["per_seed_last"] == [0.6] and got["grid_same_seeds"]["train_successes"] == 1
    assert got["grid_all_seeds"]["mean"]["50"] == pytest.approx(0.4)
    assert "| T | 1 | 50 / 100% (100) | 10 / 60% (60) | 5 / 40% (20, 60) | 2 / 1 of 3 | — | no manifest |" in md
    assert (var / "vs_grid.md").read_text() == md


def test_seeds_the_grid_lacks_stay_apart_from_the_comparison(tmp_path):
    var, grid = tmp_path / "var", tmp_path / "grid"
    _run(var / "T" / "seed0", [0.5], [True])
    _run(var / "T" / "seed3", [0.9], [True, True])
    _run(grid / "T" / "sarl" / "seed0", [0.25], [False])
    md = vs.main(var, grid)
    got = json.loads((var / "vs_grid.json").read_text())["tasks"]["T"]
    assert got["seeds"] == [0] and got["variant"]["per_seed_last"] == [0.5] and got["variant"]["train_episodes"] == 1
    assert got["variant_seeds_the_grid_lacks"] == [3] and got["variant_other_seeds"]["per_seed_last"] == [0.9]
    assert "| T | 0 | 50% (50) | 25% (25) | 25% (25) | 1 / 0 of 1 | 3: 90% (90) | no manifest |" in md


def test_refuses_a_task_with_no_seed_in_common_and_mixed_checkpoints(tmp_path):
    var, grid = tmp_path / "var", tmp_path / "grid"
    _run(var / "T" / "seed2", [0.5], [True])
    _run(grid / "T" / "sarl" / "seed0", [0.5], [True])
    with pytest.raises(SystemExit, match="no run for"):
        vs.main(var, grid)
    _run(grid / "T" / "sarl" / "seed2", [0.5], [True], checkpoint="other")
    with pytest.raises(SystemExit, match="different VLA checkpoints"):
        vs.main(var, grid)


def test_names_the_keys_the_variant_changed_and_refuses_a_grid_with_its_settings(tmp_path):
    var, grid = tmp_path / "var", tmp_path / "grid"
    paper = {"sac": {"discount": None, "num_qs": 10}, "seed": 0}
    probe = {"sac": {"discount": 0.5, "num_qs": 10}, "seed": 0}
    _run(var / "T" / "seed0", [0.5], [True], config=probe)
    _run(grid / "T" / "sarl" / "seed0", [0.25], [False], config=paper)
    md = vs.main(var, grid)
    assert json.loads((var / "vs_grid.json").read_text())["tasks"]["T"]["differs_from_grid_in"] == ["sac.discount"]
    assert md.splitlines()[-1].endswith("| sac.discount |")
    # a second seed that changed another key as well is not the same variant
    _run(var / "T" / "seed1", [0.5], [True], config={**probe, "seed": 1, "sac": {"discount": 0.5, "num_qs": 5}})
    _run(grid / "T" / "sarl" / "seed1", [0.25], [False], config={**paper, "seed": 1})
    with pytest.raises(SystemExit, match="different keys"):
        vs.main(var, grid)
    # once the grid runs the variant's settings, it is no longer the variant's baseline
    (var / "T" / "seed1" / "run.json").unlink()
    (grid / "T" / "sarl" / "seed0" / "run.json").write_text(json.dumps({"command": "train", "config": probe, "digests": {}}))
    with pytest.raises(SystemExit, match="grid's own settings"):
        vs.main(var, grid)
