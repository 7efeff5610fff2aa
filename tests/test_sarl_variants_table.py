"""scripts/sarl_variants_table.py: SARL variants from `sarl compare` grids, episodes to 80%, VLM-free columns."""

import importlib.util
import json
from pathlib import Path

import pytest

_spec = importlib.util.spec_from_file_location(
    "sarl_variants_table", Path(__file__).parents[1] / "scripts" / "sarl_variants_table.py"
)
table = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(table)


def _run(grid: Path, task: str, seed: int, rates, free=None, calls=6.0, checkpoint="abc", episodes=100):
    d = grid / task / "sarl" / f"seed{seed}"
    d.mkdir(parents=True)
    evals = []
    for i, r in enumerate(rates):
        e = {"episode": 25 * (i + 1), "success_rate": r, "vlm_calls_per_episode": calls}
        if free is not None:
            e.update(vlm_free_success_rate=free[i], vlm_free_vlm_calls_per_episode=0.0)
        evals.append(e)
    (d / "summary.json").write_text(
        json.dumps(
            {
                "task": task,
                "seed": seed,
                "episodes": episodes,
                "evals": evals,
                "vla_checkpoint": checkpoint,
                "config": {"train": {"num_episodes": 100}},
            }
        )
    )


def test_episodes_to_80_per_seed_and_on_the_mean_curve(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    _run(a, "T", 0, [0.0, 0.8, 0.9, 1.0], free=[0, 0, 0.1, 0.2])
    _run(a, "T", 1, [0.0, 0.5, 0.7, 0.75], free=[0, 0, 0.3, 0.4])
    _run(b, "T", 0, [0.0, 0.2, 0.4, 0.5])
    _run(b, "T", 1, [0.1, 0.1, 0.1, 0.1], episodes=60)  # unfinished: left out
    res = table.build([("one-hot", a), ("pe", b)])
    s = res["tasks"]["T"]["one-hot"]
    assert s["episodes_to_80_per_seed"] == [50, None]
    # mean curve: 0, 0.65, 0.8, 0.875 -> first >= 0.8 at 75
    assert s["episodes_to_80_mean_curve"] == 75
    assert s["success"][100] == pytest.approx(0.875)
    assert s["vlm_free_success"] == pytest.approx(0.3) and s["vlm_free_per_seed"] == [0.2, 0.4]
    pe = res["tasks"]["T"]["pe"]
    assert pe["seeds"] == [0] and pe["episodes_to_80_mean_curve"] is None and "vlm_free_success" not in pe
    md = table.markdown(res, "cmd")
    assert "| `T` | one-hot | 2 | 0% | 65% | 80% | 88% | 100, 75 | 75; 50, > 100 |" in md
    assert "| `T` | one-hot | 88% | 6.0 | 30% (20, 40) | 0.0 |" in md


def test_refuses_to_mix_vla_checkpoints(tmp_path):
    _run(tmp_path / "a", "T", 0, [0.5] * 4)
    _run(tmp_path / "b", "T", 0, [0.5] * 4, checkpoint="other")
    with pytest.raises(SystemExit, match="mix VLA checkpoints"):
        table.build([("a", tmp_path / "a"), ("b", tmp_path / "b")])


def test_main_writes_markdown_and_json_naming_the_command(tmp_path):
    _run(tmp_path / "g", "T", 0, [0.2, 0.4, 0.6, 0.8])
    table.main([str(tmp_path / "out"), f"one-hot={tmp_path / 'g'}"])
    got = json.loads((tmp_path / "out" / "variants.json").read_text())
    assert got["command"].startswith("python scripts/sarl_variants_table.py") and got["vla_checkpoint"] == "abc"
    assert "Made by `python scripts/sarl_variants_table.py" in (tmp_path / "out" / "variants.md").read_text()
    with pytest.raises(SystemExit):
        table.main([str(tmp_path / "out"), str(tmp_path / "g")])  # no LABEL=
