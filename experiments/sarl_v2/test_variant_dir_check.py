"""experiments/sarl_v2/variant_dir_check.py: a new seed never joins a variant directory made with other settings."""

import importlib.util
import json
from pathlib import Path

from sarl_torchrl.cli import load_config
from sarl_torchrl.utils.run_dir import make_manifest

_spec = importlib.util.spec_from_file_location("variant_dir_check", Path(__file__).parent / "variant_dir_check.py")
vdc = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(vdc)

BASE = ["method=sarl", "task=SARL-StackTower-v2", "env.reward_mode=stage_progress", "train.learning_starts=5"]


def _made(d: Path, overrides: list[str]) -> None:
    d.mkdir(parents=True)
    (d / "run.json").write_text(json.dumps(make_manifest(load_config("train", [*overrides, f"out={d}"]), "train")))


def test_a_sibling_made_at_the_old_default_is_refused_with_its_key(tmp_path, capsys):
    _made(tmp_path / "seed0", [*BASE, "seed=0", "sac.discount=null"])  # made before the default moved
    assert vdc.conflicts(tmp_path / "seed1", [*BASE, "seed=1"]) == {str(tmp_path / "seed0"): ["sac.discount"]}
    assert vdc.main([str(tmp_path / "seed1"), *BASE, "seed=1"]) == 1
    assert "sac.discount" in capsys.readouterr().err


def test_siblings_of_the_same_settings_and_the_run_itself_pass(tmp_path):
    _made(tmp_path / "seed0", [*BASE, "seed=0"])
    _made(tmp_path / "seed1", [*BASE, "seed=1", "sac.discount=null"])  # its own dir: resume=true's check, not this one
    assert vdc.conflicts(tmp_path / "seed1", [*BASE, "seed=1"]) == {}
    assert vdc.main([str(tmp_path / "seed1"), *BASE, "seed=1"]) == 0


def test_a_new_seed_is_checked_against_every_sibling(tmp_path):
    _made(tmp_path / "seed0", [*BASE, "seed=0"])
    _made(tmp_path / "seed1", [*BASE, "seed=1", "sac.discount=null"])
    assert vdc.conflicts(tmp_path / "seed2", [*BASE, "seed=2"]) == {str(tmp_path / "seed1"): ["sac.discount"]}
    assert vdc.conflicts(tmp_path / "seed2", [*BASE, "seed=2", "sac.discount=null"]) == {
        str(tmp_path / "seed0"): ["sac.discount"]
    }
