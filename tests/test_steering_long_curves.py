"""scripts/steering_long_curves.py: the long steering runs in one panel against zero-shot."""

import importlib.util
import json
from pathlib import Path

import pytest

_spec = importlib.util.spec_from_file_location(
    "steering_long_curves", Path(__file__).parents[1] / "scripts" / "steering_long_curves.py"
)
slc = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(slc)


def _run(d: Path, train, evals=None, checkpoint="abc"):
    d.mkdir(parents=True)
    (d / "episodes.csv").write_text("episode,success\n" + "".join(f"{i + 1},{s}\n" for i, s in enumerate(train)))
    if evals is not None:
        (d / "summary.json").write_text(
            json.dumps(
                {
                    "evals": [{"episode": e, "success_rate": r} for e, r in evals],
                    "grad_steps": 7,
                    "wall_time_s": 1.5,
                    "vla_checkpoint": checkpoint,
                }
            )
        )


def test_finished_runs_drawn_unfinished_only_counted(tmp_path):
    long, zs = tmp_path / "long", tmp_path / "zs"
    _run(long / "dsrl-repeated" / "seed0", [True] * 30 + [False] * 120, evals=[(50, 0.1), (150, 0.3)])
    _run(long / "residual" / "seed0", [True] * 40)
    for s, rate in enumerate([0.5, 0.6]):
        (zs / f"seed{s}").mkdir(parents=True)
        (zs / f"seed{s}" / "summary.json").write_text(json.dumps({"final_success_rate": rate, "vla_checkpoint": "abc"}))
    slc.main(long, zs)
    got = json.loads((long / "curves.json").read_text())
    assert got["zero_shot"] == {"mean": pytest.approx(0.55), "seeds": [0.5, 0.6]}
    done, partial = got["runs"]
    assert done == {
        "run": "dsrl-repeated/seed0",
        "episodes": 150,
        "finished": True,
        "training_successes_per_100": [30, 0],
        "evaluations": {"50": 0.1, "150": 0.3},
        "grad_steps": 7,
        "wall_time_s": 1.5,
    }
    assert partial == {"run": "residual/seed0", "episodes": 40, "finished": False}
    assert (long / "curves.png").stat().st_size > 0


def test_refuses_mixed_checkpoints_and_missing_zero_shot(tmp_path):
    long, zs = tmp_path / "long", tmp_path / "zs"
    _run(long / "dsrl-repeated" / "seed0", [True] * 100, evals=[(50, 0.1)], checkpoint="new")
    with pytest.raises(SystemExit, match="no zero-shot runs"):
        slc.main(long, zs)
    (zs / "seed0").mkdir(parents=True)
    (zs / "seed0" / "summary.json").write_text(json.dumps({"final_success_rate": 0.5, "vla_checkpoint": "old"}))
    with pytest.raises(SystemExit, match="different VLA checkpoints"):
        slc.main(long, zs)
