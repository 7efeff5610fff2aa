"""ManiSkillEnv: specs, keys, seeding, time limit, rendering, ParallelEnv."""

import pytest
import torch
from torchrl.envs import ParallelEnv
from torchrl.envs.utils import check_env_specs

from sarl_torchrl.envs.maniskill import ManiSkillEnv
from sarl_torchrl.envs.tasks import TASKS


@pytest.mark.parametrize("task", list(TASKS))
def test_check_env_specs_every_task(task):
    env = ManiSkillEnv(task)
    try:
        check_env_specs(env, seed=0)
        td = env.reset()
        n = len(TASKS[task].OBJECTS)
        assert td["observation", "state"].shape == (8,)
        assert td["observation", "objects"].shape == (n, 12)
        assert td["language_instruction"] == TASKS[task].INSTRUCTION
        assert set(td["stages"].keys()) == set(TASKS[task].STAGES)
        assert not td["success"].any()
        # The 8-d proprio: unit quaternion, open gripper at reset.
        assert torch.allclose(td["observation", "state"][3:7].norm(), torch.tensor(1.0), atol=1e-4)
        assert td["observation", "state"][7] == pytest.approx(0.08, abs=2e-3)
    finally:
        env.close()


def test_seeding_reproduces_episodes_and_differs_across_seeds():
    env = ManiSkillEnv("SARL-StackTower-v2")
    try:

        def first_two(seed):
            env.set_seed(seed)
            a = env.reset()["observation", "objects"].clone()
            torch.rand(1000)  # unrelated draws from the global RNG must not matter
            b = env.reset()["observation", "objects"].clone()
            return a, b

        a1, b1 = first_two(7)
        a2, b2 = first_two(7)
        a3, _ = first_two(8)
        assert torch.equal(a1, a2) and torch.equal(b1, b2)
        assert not torch.allclose(a1[:, :2], b1[:, :2])
        assert not torch.allclose(a1[:, :2], a3[:, :2])
    finally:
        env.close()


def test_time_limit_truncates_and_rollout_stops():
    env = ManiSkillEnv("SARL-PlaceCubeOnPlate-v2", max_episode_steps=5)
    try:
        r = env.rollout(50, break_when_any_done=True)
        assert r.shape == (5,)
        assert r["next", "truncated"][-1].item() and r["next", "done"][-1].item()
        assert not r["next", "terminated"].any()
        assert not r["next", "done"][:-1].any()
        assert r["next", "reward"].shape == (5, 1)
        assert (r["next", "reward"] == 0).all()  # sparse reward, no success
    finally:
        env.close()


def test_cpu_backend_refuses_batched_sim():
    with pytest.raises(ValueError, match="ParallelEnv"):
        ManiSkillEnv("SARL-PlaceCubeOnPlate-v2", num_envs=2, sim_backend="cpu")


def test_bad_arguments_are_rejected():
    with pytest.raises(ValueError, match="image"):
        ManiSkillEnv("SARL-PlaceCubeOnPlate-v2", image="sometimes")
    with pytest.raises(ValueError, match="camera"):
        ManiSkillEnv("SARL-PlaceCubeOnPlate-v2", image="step", camera="no_such_camera")


def test_any_maniskill_env_id_works():
    env = ManiSkillEnv("PickCube-v1", instruction="pick up the cube")
    try:
        check_env_specs(env, seed=0)
        td = env.reset()
        assert ("observation", "objects") not in td.keys(True)
        assert td["language_instruction"] == "pick up the cube"
        assert "is_grasped" in env.stage_names
        assert env.max_episode_steps == 50
    finally:
        env.close()


@pytest.mark.render
def test_renders_a_real_image_on_every_step_and_on_demand():
    env = ManiSkillEnv("SARL-PlaceCubeOnPlate-v2", image="step", image_size=64)
    try:
        check_env_specs(env, seed=0)
        img = env.reset()["observation", "image"]
        assert img.shape == (3, 64, 64) and img.dtype == torch.uint8
        assert img.float().std() > 10  # a scene, not a constant frame
        # The image shows the scene: lifting the red cube out of view changes the frame.
        u = env.unwrapped
        pose = u.actors["red_cube"].pose.raw_pose.clone()
        pose[:, 2] += 2.0
        u.actors["red_cube"].pose = pose
        moved = env.render_image()
        assert (moved.int() - img.int()).abs().sum() > 0
    finally:
        env.close()
    lazy = ManiSkillEnv("SARL-PlaceCubeOnPlate-v2", image="on_demand")
    try:
        assert ("observation", "image") not in lazy.observation_spec.keys(True)
        lazy.reset()
        frame = lazy.render_image()
        assert lazy.image_spec.is_in(frame)
        assert frame.float().std() > 10
    finally:
        lazy.close()


def _make_env():
    from sarl_torchrl.envs.maniskill import ManiSkillEnv

    return ManiSkillEnv("SARL-PlaceCubeOnPlate-v2")


@pytest.mark.slow
def test_parallel_env_runs_several_cpu_sims():
    penv = ParallelEnv(2, _make_env, mp_start_method="spawn")
    try:
        penv.set_seed(0)
        r = penv.rollout(3)
        assert r.shape == (2, 3)
        assert r["next", "observation", "objects"].shape == (2, 3, 4, 12)
        # Different seeds per worker -> different layouts.
        assert not torch.allclose(r[0, 0]["observation", "objects"], r[1, 0]["observation", "objects"])
    finally:
        penv.close()
