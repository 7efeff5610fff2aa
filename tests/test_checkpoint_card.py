"""scripts/checkpoint_card.py: re-scores of one checkpoint pool into the card's family rates."""

import csv
import importlib.util
import json
from pathlib import Path

import pytest

_spec = importlib.util.spec_from_file_location("checkpoint_card", Path(__file__).parents[1] / "scripts" / "checkpoint_card.py")
card = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(card)


def _score_dir(tmp: Path, name: str, digest: str, seed: int, rows: list[tuple[str, bool]], temperature=0.0) -> str:
    d = tmp / name
    d.mkdir()
    (d / "summary.json").write_text(
        json.dumps(
            {
                "seed": seed,
                "vla_checkpoint": digest,
                "config": {"eval": {"per_family": len(rows), "noise_temperature": temperature, "push_in_bin": False}},
            }
        )
    )
    with open(d / "families.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["scene", "family", "prompt", "success", "steps"])
        w.writeheader()
        for fam, ok in rows:
            w.writerow({"scene": "S", "family": fam, "prompt": "p", "success": ok, "steps": 10})
    return str(d)


def test_pooling_counts_every_segment_in_family_order(tmp_path):
    a = _score_dir(tmp_path, "a", "abc", 0, [("push", True), ("pick", False), ("push", False)])
    b = _score_dir(tmp_path, "b", "abc", 1, [("push", True), ("push", True), ("pick", True)])
    rates, segments, how, temperature = card.pooled([a, b], "abc")
    assert list(rates) == ["pick", "push"]  # demos.FAMILIES order
    assert rates == {"pick": 0.5, "push": 0.75} and segments == {"pick": 2, "push": 4}
    assert [h["seed"] for h in how] == [0, 1] and temperature == 0.0


def test_pooling_refuses_another_checkpoint_or_mixed_temperatures(tmp_path):
    a = _score_dir(tmp_path, "a", "abc", 0, [("push", True)])
    other = _score_dir(tmp_path, "b", "def", 1, [("push", True)])
    with pytest.raises(ValueError, match="not this run's"):
        card.pooled([a, other], "abc")
    hot = _score_dir(tmp_path, "c", "abc", 2, [("push", True)], temperature=1.0)
    with pytest.raises(ValueError, match="temperatures"):
        card.pooled([a, hot], "abc")


def test_the_card_command_lists_every_setting_that_departs_from_the_pretraining_defaults():
    from omegaconf import OmegaConf

    cfg = OmegaConf.to_container(OmegaConf.load(Path(__file__).parents[1] / "sarl_torchrl/configs/pretrain-vla.yaml"))
    assert card._departures(cfg) == " (configs/pretrain-vla.yaml defaults)"
    cfg["model"]["yaw_features"], cfg["train"]["init_from"], cfg["train"]["steps"] = "symmetric", "flow_vla.safetensors", 5000
    cfg["out"], cfg["data"]["load"] = "elsewhere", "demos.pt"  # where a run wrote and read: not a setting
    assert card._departures(cfg) == " model.yaw_features=symmetric train.steps=5000 train.init_from=flow_vla.safetensors"
