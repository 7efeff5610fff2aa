"""SkillVLA in the sim: atomic prompts work, the TensorDict API, noise is seeded."""

import pytest
import torch

from sarl_torchrl.envs.maniskill import ManiSkillEnv
from sarl_torchrl.vla import CHUNK_KEY, SkillVLA


def run_prompt(env, vla, prompt, steps):
    td = env.reset()
    vla.reset()
    for _ in range(steps):
        chunk = vla.act(td["observation", "state"][None], td["observation", "objects"][None], [prompt])
        td["action"] = chunk[0, 0]
        td = env.step(td)["next"]
    return td


@pytest.fixture(scope="module")
def env():
    e = ManiSkillEnv("SARL-PlaceCubeOnPlate-v2")
    yield e
    e.close()


def test_pick_prompt_lifts_the_named_cube(env):
    env.set_seed(0)
    run_prompt(env, SkillVLA(), "pick up the blue cube", 70)
    u = env.unwrapped
    assert bool(u.is_grasped("blue_cube")) and bool(u.is_lifted("blue_cube"))
    assert not bool(u.is_lifted("red_cube"))


def test_tensordict_forward_and_chunk_shape(env):
    td = env.reset()
    out = SkillVLA()(td.clone().set_non_tensor("language_instruction", "move left"))
    assert out[CHUNK_KEY].shape == (1, 7)  # batch [] env: [chunk_size=1, action_dim]


def test_action_noise_is_seeded(env):
    env.set_seed(0)
    td = env.reset()
    s, o = td["observation", "state"][None], td["observation", "objects"][None]
    a = SkillVLA(action_noise=0.1, seed=5).act(s, o, ["move left"])
    b = SkillVLA(action_noise=0.1, seed=5).act(s, o, ["move left"])
    c = SkillVLA(action_noise=0.1, seed=6).act(s, o, ["move left"])
    assert torch.equal(a, b) and not torch.equal(a, c)
    assert torch.equal(a[..., 6], SkillVLA().act(s, o, ["move left"])[..., 6])  # gripper stays clean
