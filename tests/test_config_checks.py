"""Every bad config value of the table in docs/configuration.md exits 2 with one line naming the key."""

from pathlib import Path

import pytest

from sarl_torchrl.cli import main
from sarl_torchrl.configs.checks import RULES, ConfigError, markdown_table, validate


@pytest.mark.parametrize("rule", RULES, ids=lambda r: r.key)
def test_each_rule_refuses_its_bad_example(rule, tmp_path, capsys):
    from sarl_torchrl.cli import load_config
    from sarl_torchrl.configs.checks import _MISSING, _get

    command = next(c for c in rule.commands if _get(load_config(c, []), rule.key) is not _MISSING)
    rc = main([command, f"{rule.key}={rule.bad}", f"out={tmp_path}"])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.count("\n") == 1 and rule.key in err and rule.allowed in err, err
    assert not any(tmp_path.iterdir())  # refused before anything was written


@pytest.mark.parametrize("command", ["train", "eval", "oracle", "compare"])
def test_an_unknown_task_is_one_line(command, tmp_path, capsys):
    assert main([command, "task=SARL-NoSuchTask-v1", f"out={tmp_path}"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "task=SARL-NoSuchTask-v1" in err and "SARL-PlaceCubeOnPlate-v2" in err


def test_train_needs_one_task_not_all(tmp_path, capsys):
    assert main(["train", "task=all", f"out={tmp_path}"]) == 2
    assert "task=all is not allowed" in capsys.readouterr().err


def test_a_task_without_a_decision_length_needs_one(tmp_path, capsys):
    assert main(["train", "task=PickCube-v1", f"out={tmp_path}"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "outer_policy.high_level_step" in err and "PickCube-v1" in err


def test_good_values_pass(tmp_path):
    from sarl_torchrl.cli import load_config
    from sarl_torchrl.configs.checks import validate

    for command in ("train", "eval", "oracle", "compare"):
        validate(load_config(command, [f"out={tmp_path}"]), command)
    for method in ("dsrl", "residual", "icl_vlm", "zero_shot"):
        validate(load_config("train", [f"method={method}"]), "train")


def test_the_configuration_page_lists_every_check():
    page = (Path(__file__).parents[1] / "docs" / "configuration.md").read_text()
    assert markdown_table() in page, (
        "docs/configuration.md's table of config checks is stale: paste configs.checks.markdown_table()"
    )


@pytest.mark.parametrize(
    "args,key",
    [
        (["env.num_workers=2", "train.human_demos=1"], "env.num_workers=2"),
        (["env.num_envs=4"], "env.num_envs=4"),
        (["env.num_envs=4", "env.sim_backend=gpu", "train.human_demos=1"], "env.num_envs=1"),
    ],
)
def test_many_env_settings_that_cannot_run_are_one_line(args, key, tmp_path, capsys):
    assert main(["train", *args, f"out={tmp_path}"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and key in err, err
    assert not any(tmp_path.iterdir())


def test_a_pixel_q_function_is_allowed_under_the_camera_and_its_shift_and_compile_only_on_sarls_pixels():
    from sarl_torchrl.cli import load_config

    pixels = ["env.observation=camera", "outer_policy.obs=pixels", "vlm=image", "sac.image_shift=4", "sac.compile=true"]
    validate(load_config("train", pixels), "train")
    small = load_config("train", [*pixels, "perception.image_size=128", "outer_policy.image_resolution=[192,192]"])
    with pytest.raises(ConfigError, match=r"perception\.image_size=128 is not allowed with outer_policy\.obs=pixels"):
        validate(small, "train")
    for key in ("sac.image_shift=4", "sac.compile=true"):
        for extra, why in ((["outer_policy.obs=perceived"], "outer_policy.obs=perceived"), (["method=dsrl"], "method=dsrl")):
            cfg = load_config("train", ["env.observation=camera", "vlm=image", "outer_policy.obs=pixels", key, *extra])
            with pytest.raises(ConfigError, match=rf"{key.split('=')[0]}=\S+ is not allowed with .*{why}"):
                validate(cfg, "train")


def test_every_shipped_experiment_composes_and_passes_the_checks_for_every_method():
    from sarl_torchrl.cli import load_config

    experiments = sorted(p.stem for p in (Path(__file__).parents[1] / "sarl_torchrl/configs/experiment").glob("*.yaml"))
    assert {"grid", "grid_camera", "grid_camera_pixels", "paper_real"} <= set(experiments)
    for name in experiments:
        for method in ("sarl", "dsrl", "residual", "icl_vlm", "zero_shot"):
            cfg = load_config("train", [f"+experiment={name}", f"method={method}"])
            validate(cfg, "train")
            if name == "paper_real":
                assert cfg.train.human_demos == (3 if method == "sarl" else 0) and cfg.env.reward_mode == "sparse"
            if name == "grid_camera_pixels" and method == "sarl":
                assert cfg.outer_policy.obs == "pixels" and cfg.env.observation == "camera" and cfg.sac.image_shift == 0


def test_sacs_steering_settings_are_the_authors_for_the_baselines_and_refused_elsewhere():
    from sarl_torchrl.cli import load_config

    for method in ("dsrl", "residual"):
        cfg = load_config("train", [f"method={method}"])
        validate(cfg, "train")
        assert (cfg.sac.critic_reduction, cfg.sac.backup_entropy, cfg.sac.actor_head_init) == ("mean", False, "orthogonal")
        assert cfg.train.warmup == "gaussian" and cfg.eval.deterministic is False
    assert load_config("train", []).sac.critic_reduction == "min"  # SARL's own reduction is unchanged
    for key in ("train.warmup=gaussian", "sac.backup_entropy=false", "sac.actor_head_init=orthogonal"):
        for method in ("sarl", "icl_vlm"):
            with pytest.raises(ConfigError, match=rf"{key.split('=')[0]}=\S+ is not allowed with method={method}"):
                validate(load_config("train", [f"method={method}", key]), "train")


def test_an_experiment_sets_per_task_values_and_the_command_line_wins():
    from sarl_torchrl.cli import load_config

    real = ["+experiment=paper_real"]
    cfg = load_config("train", [*real, "task=SARL-RightPlateAndBin-v3"])
    assert (cfg.outer_policy.cache_size, cfg.outer_policy.action_dim, cfg.sac.softmax_temp) == (100, 100, 0.5)
    assert "per_task" not in cfg and "per_method" not in cfg  # the manifest holds values only
    assert load_config("train", [*real, "task=SARL-StackTower-v2"]).outer_policy.cache_size == 32  # no entry: the file's
    assert load_config("train", [*real, "task=SARL-RightPlateAndBin-v3", "sac.softmax_temp=0.3"]).sac.softmax_temp == 0.3
