"""The robot interface: a user's `Robot` behind `RobotEnv` gives the pipeline what the sim gives it.

`SimRobot` (the sim behind the interface) steps exactly like `ManiSkillEnv(observation="camera")`; a SARL
training run over a user's robot (`helper_robots.LabRobot`: reached only through the `Robot` methods, its
task an unregistered name) gives the same episodes and evaluations as the run on the sim, the candidate
diagnostic aside (a robot has no simulator to plan from); `sarl console`'s session steers it; bad robots
and configs are refused in one line.
"""

from __future__ import annotations

import csv

import helper_robots
import pytest
import torch
from test_camera_firewall import TRAIN as CAMERA_TRAIN
from torchrl.envs.utils import check_env_specs

from sarl_torchrl.cli import main
from sarl_torchrl.configs import load_config
from sarl_torchrl.configs.checks import ConfigError, validate
from sarl_torchrl.envs.maniskill import ManiSkillEnv
from sarl_torchrl.envs.robot import RobotEnv, SimRobot
from sarl_torchrl.recipes.parts import make_robot

TASK = "SARL-PlaceCubeOnPlate-v2"
LAB = [f"env.robot={{_target_:helper_robots.LabRobot,hardware:{TASK}}}", "task=lab-place", "outer_policy.high_level_step=60"]
TRAIN = ["method=sarl", "vlm=image", *CAMERA_TRAIN]  # the camera firewall test's tiny camera-only SARL run


def test_the_sim_behind_the_robot_interface_steps_like_the_sim():
    sim = ManiSkillEnv(TASK, observation="camera", device="cpu")
    robot = RobotEnv(SimRobot(TASK))
    try:
        check_env_specs(robot)
        for spec in ("observation_spec", "action_spec", "reward_spec", "done_spec"):
            assert getattr(sim, spec) == getattr(robot, spec), spec
        assert robot.calibration() == sim.calibration() and robot.declared_objects == sim.declared_objects
        assert (robot.instruction, robot.stage_names, robot.max_episode_steps) == (sim.instruction, sim.stage_names, 120)
        actions = torch.rand(40, 7, generator=torch.Generator().manual_seed(0)) * 2.4 - 1.2  # some outside the box
        rollouts = []
        for env in (sim, robot):
            env.schedule_episodes(5, [3], 1)
            td, rows = env.reset(), []
            rows.append(td.exclude("language_instruction"))
            for a in actions:
                td = env.step(td.set("action", a))["next"]
                rows.append(td.exclude("language_instruction"))
            rollouts.append(rows)
        for a, b in zip(*rollouts):
            assert (a == b).all()
        assert int(rollouts[1][0]["episode_seed"]) == 8 and not rollouts[1][-1]["observation", "state"].equal(
            rollouts[1][0]["observation", "state"]
        )
        rgb, depth = robot.render_cameras(("global",), depth=True)["global"]
        assert rgb.equal(sim.render_image()) and depth.dtype == torch.int16
    finally:
        sim.close()
        robot.close()


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_a_run_on_a_users_robot_equals_the_run_on_the_sim(tmp_path):
    helper_robots.MADE.clear()
    assert main(["train", *TRAIN, f"out={tmp_path / 'sim'}"]) == 0
    assert main(["train", *TRAIN, *LAB, f"out={tmp_path / 'robot'}"]) == 0
    assert helper_robots.MADE == ["lab-robot"]  # training and evaluation drove the one robot
    for name in ("episodes.csv", "evals.csv"):
        sim, robot = _rows(tmp_path / "sim" / name), _rows(tmp_path / "robot" / name)
        assert len(sim) == len(robot) > 0
        for a, b in zip(sim, robot):
            if name == "episodes.csv":  # the candidate diagnostic plans in the simulator: a robot has none
                assert a.pop("oracle_in_candidates") != "" and b.pop("oracle_in_candidates") == ""
            assert a == b, name


def test_the_console_steers_a_users_robot(tmp_path):
    from sarl_torchrl.console.session import ConsoleSession

    cfg = load_config("console", [*TRAIN, *LAB, f"out={tmp_path}"])
    validate(cfg, "console")
    session = ConsoleSession(cfg)
    try:
        s = session.send("pick up the red cube")
        assert [d["prompt"] for d in s["decisions"]] == ["pick up the red cube"] and s["task"] == "lab-place"
        assert session.frame_png()[:8] == b"\x89PNG\r\n\x1a\n"
        assert session.label(success=False)["episode"] == 1
    finally:
        session.close()


def _refusal(*overrides, command="train"):
    with pytest.raises(ConfigError) as err:
        validate(load_config(command, [f"task={TASK}", *overrides]), command)
    return str(err.value)


def test_configs_a_robot_cannot_run_are_refused():
    assert "env.observation=state is not allowed with env.robot=sim" in _refusal("env.robot=sim")
    assert "a robot is one env" in _refusal("env.robot=sim", "env.observation=camera", "env.num_envs=2")
    assert "env.reward_mode=dense is not allowed" in _refusal("env.robot=sim", "env.observation=camera", "env.reward_mode=dense")
    assert "env.robot='arm' is not allowed" in _refusal("env.robot=arm", "env.observation=camera")
    lab = [*LAB, "env.observation=camera", "outer_policy.obs=perceived"]
    assert "one robot is one env worker" in _refusal(*lab, "env.num_workers=2")
    assert "method=prompt_oracle is not allowed" in _refusal(*lab[:-1], "method=prompt_oracle", command="eval")
    assert "outer_policy.high_level_step=null is not allowed for task=lab-place" in _refusal(
        *lab, "outer_policy.high_level_step=null"
    )
    validate(load_config("train", [f"task={TASK}", *lab]), "train")  # a user's task needs no registration
    cfg = load_config("train", [f"task={TASK}", "env.robot={_target_:collections.OrderedDict}", *lab[-2:]])
    with pytest.raises(ConfigError, match="not a sarl_torchrl.envs.robot.Robot subclass"):
        make_robot(cfg, TASK, 64)


class _FloatCamera(helper_robots.LabRobot):
    def capture(self, names, depth=False):
        return {n: v.float() for n, v in super().capture(names, depth).items()}


def test_a_robot_that_breaks_the_contract_is_told_which_part():
    with pytest.raises(TypeError, match="needs a sarl_torchrl.envs.robot.Robot"):
        RobotEnv(object())
    env = RobotEnv(_FloatCamera(TASK))
    try:
        with pytest.raises(ValueError, match=r"_FloatCamera.capture\('global'\) must give uint8 \[3, H, W\]"):
            env.render_image()
    finally:
        env.close()
