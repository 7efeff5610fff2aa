"""SARL's default discount follows the reward (configs/method/sarl.yaml, configs/__init__.py)."""

import pytest

from sarl_torchrl.cli import load_config
from sarl_torchrl.configs.checks import validate
from sarl_torchrl.utils.run_dir import make_manifest


@pytest.mark.parametrize(
    "overrides, expected",
    [
        (["env.reward_mode=stage_progress"], 0.5),  # measured default with the stage reward
        (["env.reward_mode=sparse"], None),  # the paper's 1 - 1/H: credit over all H decisions
        (["env.reward_mode=dense"], None),  # not measured: the paper's rule
        (["env.reward_mode=stage_progress", "sac.discount=null"], None),  # forcing 1 - 1/H
        (["env.reward_mode=stage_progress", "sac.discount=0.9"], 0.9),
        (["method=dsrl", "env.reward_mode=stage_progress"], None),  # the steering baselines keep the paper's
        (["method=residual", "env.reward_mode=stage_progress"], None),
    ],
)
def test_the_discount_resolves_from_method_and_reward(overrides, expected, tmp_path):
    cfg = load_config("train", [*overrides, f"out={tmp_path}"])
    validate(cfg, "train")
    assert cfg.sac.discount == expected


def test_the_manifest_records_the_resolved_number_not_the_rule(tmp_path):
    stage = make_manifest(load_config("train", ["env.reward_mode=stage_progress", f"out={tmp_path}"]), "train")
    sparse = make_manifest(load_config("train", ["env.reward_mode=sparse", f"out={tmp_path}"]), "train")
    assert stage["config"]["sac"]["discount"] == 0.5 and sparse["config"]["sac"]["discount"] is None
