"""`sarl compare`: the grid runner (resume, kept and unfinished runs checked) and the aggregation (curves, table)."""

import json

import numpy as np
import pytest

from sarl_torchrl.cli import load_config, main
from sarl_torchrl.grid import compare as C
from sarl_torchrl.utils.run_dir import RunDirError

TASK = "SARL-RightPlateAndBin-v3"


def _summary(method, seed, evals, learns=True, **extra):
    s = {
        "command": "train",
        "task": TASK,
        "method": method,
        "seed": seed,
        "episodes": 100 if learns else 0,
        "evals": [{"episode": e, "env_steps": 240 * e, "success_rate": r, "num_evaluations": 20} for e, r in evals],
        "final_success_rate": evals[-1][1],
        "wall_time_s": 60.0,
        "env_steps": 240 * evals[-1][0],
        "config": {
            "method": method,
            "task": TASK,
            "seed": seed,
            # what +experiment=grid (compare's default protocol) sets, SARL's per-method values included
            "env": {"reward_mode": "stage_progress"},
            "eval": {"eval_every": 25, "num_evaluations": 20, **({"vlm_free": True} if method == "sarl" else {})},
            "train": {"num_episodes": 100, "multi_grad_step": 20},
            **({"sac": {"discount": 0.5}} if method == "sarl" else {}),
        },
        **extra,
    }
    if not learns:
        s["learns"] = False
    return s


def _write(out, s):
    d = C.run_dir(out, TASK, s["method"], s["seed"])
    d.mkdir(parents=True, exist_ok=True)
    (d / "summary.json").write_text(json.dumps(s))


@pytest.fixture
def grid(tmp_path):
    _write(tmp_path, _summary("sarl", 0, [(50, 0.6), (100, 0.8)]))
    _write(tmp_path, _summary("sarl", 1, [(50, 0.4), (100, 0.9)]))
    _write(tmp_path, _summary("dsrl", 0, [(50, 0.0), (100, 0.1)]))
    _write(tmp_path, _summary("icl_vlm", 0, [(0, 0.3)], learns=False))
    return tmp_path


def test_curve_is_the_mean_and_standard_error_over_seeds(grid):
    found = C.collect(grid, [TASK], ["sarl", "dsrl", "icl_vlm"], [0, 1])
    xs, mean, se, n = C.curve(found[TASK]["sarl"])
    assert xs.tolist() == [50, 100] and n == 2
    assert mean.tolist() == pytest.approx([0.5, 0.85])
    assert se.tolist() == pytest.approx([np.std([0.6, 0.4], ddof=1) / np.sqrt(2), np.std([0.8, 0.9], ddof=1) / np.sqrt(2)])
    xs, _, _, _ = C.curve(found[TASK]["sarl"], "env_steps")
    assert xs.tolist() == [12000, 24000]


def test_table_margin_and_figures(grid, tmp_path):
    found = C.collect(grid, [TASK], ["sarl", "dsrl", "icl_vlm"], [0, 1])
    rows = C.table_rows(found, [50, 100])
    by = {r["method"]: r for r in rows}
    assert by["sarl"]["ep100"] == [0.8, 0.9] and by["dsrl"]["ep100"] == [0.1]
    assert by["icl_vlm"]["ep50"] == [0.3] and by["icl_vlm"]["learns"] is False  # flat: one evaluation
    m = C.margins(rows, 100, seeds=2)[TASK]
    assert m["best_other"] == "icl_vlm" and m["margin"] == pytest.approx(0.85 - 0.3) and m["complete"] is False
    # the grid asked for 2 seeds: DSRL and ICL-VLM have one each, Residual RL none
    assert m["missing"] == ["DSRL 1 of 2 seeds", "Residual RL 0 of 2 seeds", "ICL-VLM 1 of 2 seeds"]
    assert C.margins(rows, 100, seeds=1)[TASK]["missing"] == ["Residual RL 0 of 1 seed"]
    C.write_table(tmp_path / "t.md", rows, [50, 100], {TASK: m}, "sarl compare")
    text = (tmp_path / "t.md").read_text()
    assert "85% (80, 90)" in text and "+55" in text
    assert "(not all run yet: DSRL 1 of 2 seeds; Residual RL 0 of 2 seeds; ICL-VLM 1 of 2 seeds)" in text
    C.plot(tmp_path / "c.png", found, ["sarl", "dsrl", "icl_vlm"], "episode", 100)
    C.plot(tmp_path / "s.png", found, ["sarl", "dsrl", "icl_vlm"], "env_steps", 100)
    assert (tmp_path / "c.png").stat().st_size > 0 and (tmp_path / "s.png").stat().st_size > 0


def test_a_kept_run_must_match_the_settings_asked_for(grid):
    cfg = load_config("compare", [f"task={TASK}", f"out={grid}"])
    d = C.run_dir(grid, TASK, "sarl", 0)
    s = json.loads((d / "summary.json").read_text())
    C._check_kept(s, C.run_overrides(cfg, TASK, "sarl", 0), d)  # same settings: fine
    cfg = load_config("compare", [f"task={TASK}", f"out={grid}", 'overrides.sarl=["train.multi_grad_step=4"]'])
    with pytest.raises(RunDirError, match="multi_grad_step"):
        C._check_kept(s, C.run_overrides(cfg, TASK, "sarl", 0), d)
    # A value the protocol's file sets (+experiment=grid: SARL's discount 0.5) is checked too.
    s["config"]["sac"]["discount"] = None
    cfg = load_config("compare", [f"task={TASK}", f"out={grid}"])
    with pytest.raises(RunDirError, match="sac.discount: run has None, asked 0.5"):
        C._check_kept(s, C.run_overrides(cfg, TASK, "sarl", 0), d)


def test_a_kept_flow_run_must_come_from_the_current_checkpoint(grid):
    from sarl_torchrl.vla.flow import checkpoint_digest

    cfg = load_config("compare", [f"task={TASK}", f"out={grid}"])
    d = C.run_dir(grid, TASK, "sarl", 0)
    s = json.loads((d / "summary.json").read_text())
    s["config"]["vla"] = {"name": "flow", "checkpoint": None}
    s["vla_checkpoint"] = checkpoint_digest()
    C._check_kept(s, C.run_overrides(cfg, TASK, "sarl", 0), d)
    for stale in ("0123456789abcdef", None):  # another FlowVLA, or a run from before digests were kept
        s["vla_checkpoint"] = stale
        with pytest.raises(RunDirError, match="FlowVLA checkpoint"):
            C._check_kept(s, C.run_overrides(cfg, TASK, "sarl", 0), d)


def test_an_unfinished_run_with_other_settings_is_refused_before_anything_runs(tmp_path):
    from sarl_torchrl.utils.run_dir import atomic_write_json, make_manifest

    cfg = load_config("compare", [f"task={TASK}", "methods=[zero_shot]", "seeds=[0]", f"out={tmp_path}"])
    d = C.run_dir(tmp_path, TASK, "zero_shot", 0)
    ov = C.run_overrides(cfg, TASK, "zero_shot", 0)
    atomic_write_json(d / "run.json", make_manifest(load_config("train", [*ov, "eval.num_evaluations=3", f"out={d}"]), "train"))
    with pytest.raises(RunDirError, match=r"eval.num_evaluations: run has 3, now 20"):
        C.run_grid(cfg, tmp_path, [TASK])
    assert not (d / "run.log").exists()  # nothing was launched
    atomic_write_json(d / "run.json", make_manifest(load_config("train", [*ov, f"out={d}"]), "train"))
    C._check_manifest(d, ov)  # the same settings: it would be resumed


def test_runs_outside_the_asked_grid_are_reported_not_dropped_silently(grid, capsys):
    assert C.left_out(grid, [TASK], ["sarl", "dsrl", "icl_vlm"], [0, 1]) == []
    assert C.left_out(grid, [TASK], ["sarl"], [0]) == [f"{TASK}/dsrl/seed0", f"{TASK}/icl_vlm/seed0", f"{TASK}/sarl/seed1"]
    assert main(["compare", f"task={TASK}", "methods=[sarl]", "seeds=[0,1]", "aggregate_only=true", f"out={grid}"]) == 0
    s = json.loads((grid / "summary.json").read_text())
    assert s["left_out"] == [f"{TASK}/dsrl/seed0", f"{TASK}/icl_vlm/seed0"]
    assert "2 finished run(s)" in capsys.readouterr().err
    made_by = (grid / "compare.md").read_text().splitlines()[-1]  # no other grid's make target for these runs
    assert made_by.startswith("Table rebuilt from the runs on disk") and "make compare-results" not in made_by


def test_compare_runs_the_missing_runs_then_aggregates(tmp_path):
    args = [
        "compare",
        f"task={TASK}",
        "methods=[zero_shot,icl_vlm]",
        "seeds=[0]",
        "video_seed=-1",
        "jobs=2",
        'common=["vla=skill","eval.num_evaluations=1"]',
        f"out={tmp_path}",
    ]
    assert main(args) == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["missing"] == [] and s["failures"] == []
    assert {r["method"] for r in s["rows"]} == {"zero_shot", "icl_vlm"}
    assert (tmp_path / "curves.png").exists() and (tmp_path / "compare.md").exists()
    mtime = (C.run_dir(tmp_path, TASK, "zero_shot", 0) / "summary.json").stat().st_mtime
    assert main(args) == 0  # everything is kept the second time
    assert (C.run_dir(tmp_path, TASK, "zero_shot", 0) / "summary.json").stat().st_mtime == mtime


def test_no_run_starts_after_start_until_min_and_the_rest_are_reported(tmp_path, capsys):
    args = [
        "compare",
        f"task={TASK}",
        "methods=[zero_shot,icl_vlm]",
        "seeds=[0]",
        "video_seed=-1",
        "jobs=1",
        'common=["vla=skill","eval.num_evaluations=1"]',
        "start_until_min=0",
        f"out={tmp_path}",
    ]
    assert main(args) == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["missing"] == [f"{TASK}/zero_shot/seed0", f"{TASK}/icl_vlm/seed0"] and s["failures"] == []
    assert "2 run(s) not started (start_until_min=0)" in capsys.readouterr().err
    assert not C.run_dir(tmp_path, TASK, "zero_shot", 0).exists()  # nothing was launched, nothing to resume


def test_a_dry_run_lists_the_runs_and_writes_nothing(tmp_path, capsys):
    args = ["compare", f"task={TASK}", "methods=[zero_shot,sarl]", "seeds=[0,1]", "dry_run=true", f"out={tmp_path}"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert sum(line.startswith("sarl_torchrl.cli train") for line in out.splitlines()) == 4
    assert f"out={C.run_dir(tmp_path, TASK, 'sarl', 1)}" in out
    assert "wrote" not in out and list(tmp_path.iterdir()) == []


def test_the_prompt_oracle_ceiling_is_drawn_only_for_the_runs_vla_checkpoint(tmp_path):
    out, oracle = tmp_path / "grid", tmp_path / "oracle"
    for seed, rate in ((0, 0.8), (1, 0.9)):
        _write(out, _summary("sarl", seed, [(50, 0.5), (100, rate)], vla="flow", vla_checkpoint="abc"))
    (oracle / TASK).mkdir(parents=True)
    c = {
        "method": "prompt_oracle",
        "task": TASK,
        "episodes": 50,
        "final_success_rate": 0.96,
        "vla": "flow",
        "vla_checkpoint": "abc",
    }
    (oracle / TASK / "summary.json").write_text(json.dumps(c))
    found = C.collect(out, [TASK], ["sarl"], [0, 1])
    ceiling, skipped = C.ceilings(oracle, found)
    assert ceiling[TASK]["rate"] == 0.96 and not skipped
    rows = C.table_rows(found, [50, 100])
    C.write_table(tmp_path / "t.md", rows, [50, 100], {}, "sarl compare", ceiling=ceiling)
    text = (tmp_path / "t.md").read_text()
    assert "| 96% (50 layouts, flow) | 85% (80, 90) | 89% |" in text  # 0.85 / 0.96
    C.plot(tmp_path / "c.png", found, ["sarl"], "episode", 100, ceiling)
    assert (tmp_path / "c.png").stat().st_size > 0
    # another checkpoint's oracle is not this grid's ceiling
    (oracle / TASK / "summary.json").write_text(json.dumps({**c, "vla_checkpoint": "old"}))
    ceiling, skipped = C.ceilings(oracle, found)
    assert ceiling == {} and "old" in skipped[TASK] and "abc" in skipped[TASK]
    assert C.ceilings(None, found) == ({}, {})
    assert "no " in C.ceilings(tmp_path / "nowhere", found)[1][TASK]


def test_runs_made_with_listed_equivalent_task_sources_are_kept_and_named(grid, monkeypatch):
    from sarl_torchrl.envs import task_code

    monkeypatch.setitem(task_code.EQUIVALENT_TASK_CODE, TASK, [("c0ffee0", "a" * 64), ("beef001", "b" * 64)])
    for (method, seed), digest in {("sarl", 0): "a" * 64, ("sarl", 1): "b" * 64, ("dsrl", 0): "c" * 64}.items():
        (C.run_dir(grid, TASK, method, seed) / "run.json").write_text(json.dumps({"digests": {"task_code": digest}}))
    found = C.collect(grid, [TASK], ["sarl", "dsrl"], [0, 1])
    assert C.task_code_versions(grid, found, [0, 1]) == {TASK: ["c0ffee0", "beef001", "cccccccccccc"]}
    assert C.task_code_versions(grid, {TASK: {"sarl": found[TASK]["sarl"]}}, [0, 1]) == {TASK: ["c0ffee0", "beef001"]}
    assert C.task_code_versions(grid, {TASK: {"sarl": found[TASK]["sarl"]}}, [0]) == {}


def test_a_task_list_from_the_command_line_is_written_to_the_summary(grid):
    # task=[a,b] reaches the recipe as an OmegaConf ListConfig, which json cannot write.
    assert (
        main(["compare", f"task=[{TASK}]", "methods=[sarl,dsrl,icl_vlm]", "seeds=[0,1]", "aggregate_only=true", f"out={grid}"])
        == 0
    )
    assert json.loads((grid / "summary.json").read_text())["task"] == [TASK]
