"""VLATransform (the VLA as a transform) and the reset-to-home controller, in the real sim."""

import pytest
import torch
from torchrl.envs import Compose, RewardSum, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs

from sarl_torchrl.envs.maniskill import ManiSkillEnv
from sarl_torchrl.transforms import ResetHomeController, VLATransform, is_reset_home
from sarl_torchrl.vla import SkillVLA
from sarl_torchrl.vla.base import VLA

TASK = "SARL-PlaceCubeOnPlate-v1"


class RecordingVLA(VLA):
    """Moves +x at a fixed speed and records the TCP position it was queried with."""

    def __init__(self, chunk_size=10):
        super().__init__(chunk_size=chunk_size)
        self.queried, self.resets, self.noises = [], 0, []

    def act(self, state, objects, prompts, noise=None, image=None):
        self.queried.append((state[:, :3].clone(), list(prompts)))
        self.noises.append(noise)
        a = torch.zeros(state.shape[0], self.chunk_size, 7)
        a[..., 0] = 0.15
        a[..., 6] = 1.0
        return a

    def reset(self, mask=None):
        self.resets += 1


@pytest.fixture
def base():
    env = ManiSkillEnv(TASK, image="on_demand")
    yield env
    env.close()


def make(base, vla, prompts, **kw):
    return TransformedEnv(base, Compose(VLATransform(vla, prompts, **kw), StepCounter(), RewardSum()))


def test_specs_and_stock_transforms(base):
    env = make(base, SkillVLA(), ["pick up the red cube", "reset to home"], high_level_step=5, render_image=True)
    check_env_specs(env)
    assert env.action_spec.space.n == 2
    td = env.rollout(3)
    assert td["next", "observation", "image"].shape == (3, 3, 64, 64)
    assert td["next", "step_count"].flatten().tolist() == [1, 2, 3]  # StepCounter counts decisions
    assert td["next", "base_steps"].flatten().tolist() == [5, 5, 5]


def test_chunks_are_requeried_with_fresh_observations(base):
    vla = RecordingVLA(chunk_size=10)
    env = make(base, vla, ["move forward"], high_level_step=20, policy_chunk_size=5)
    td = env.reset()
    td["action"] = torch.tensor(0)
    nxt = env.step(td)["next"]
    assert int(nxt["base_steps"]) == 20
    assert len(vla.queried) == 4  # every 5 base steps
    xs = [float(s[0, 0]) for s, _ in vla.queried]
    assert all(b > a + 0.005 for a, b in zip(xs, xs[1:])), xs  # each query saw the arm further along
    assert xs[0] == pytest.approx(float(td["observation", "state"][0]))
    assert all(p == ["move forward"] for _, p in vla.queried)
    assert float(nxt["observation", "state"][0]) > xs[-1]


def test_early_stop_on_done_and_reward_sum(base):
    vla = RecordingVLA(chunk_size=10)
    env = make(base, vla, ["anything"], high_level_step=500)  # longer than the 120-step horizon
    td = env.reset()
    td["action"] = torch.tensor(0)
    nxt = env.step(td)["next"]
    assert int(nxt["base_steps"]) == base.max_episode_steps
    assert bool(nxt["truncated"]) and bool(nxt["done"])
    assert int(base.unwrapped.elapsed_steps[0]) == base.max_episode_steps  # no step after done


def test_success_stops_the_decision_and_reward_is_summed():
    base = ManiSkillEnv(TASK, reward_mode="dense")
    try:
        prompts = ["pick up the red cube", "place it on the green plate"]
        env = make(base, SkillVLA(), prompts, high_level_step=60)
        env.set_seed(3)
        td = env.reset()
        td["action"] = torch.tensor(0)
        first = env.step(td)["next"]
        # dense reward = number of stages done at each step, summed over the decision's base steps
        assert float(first["reward"]) >= 1.0 and int(first["base_steps"]) == 60
        first["action"] = torch.tensor(1)
        second = env.step(first)["next"]
        assert bool(second["success"]) and bool(second["done"]) and int(second["base_steps"]) < 60
        assert float(second["episode_reward"]) == pytest.approx(float(first["reward"]) + float(second["reward"]))
    finally:
        base.close()


def test_prompt_list_is_read_live_and_bad_index_rejected(base):
    prompts = ["move left", "move right"]
    vla = RecordingVLA()
    env = make(base, vla, prompts, high_level_step=3)
    td = env.reset()
    prompts[1] = "move up"
    td["action"] = torch.tensor(1)
    nxt = env.step(td)["next"]
    assert nxt["prompt"] == "move up" and vla.queried[-1][1] == ["move up"]
    nxt["action"] = torch.tensor(2)
    with pytest.raises(IndexError):
        env.step(nxt)


def test_reset_home_is_routed_to_the_controller_and_gets_home(base):
    vla = RecordingVLA()
    env = make(base, vla, ["move forward", "reset to home"], high_level_step=30)
    env.set_seed(1)
    td = env.reset()
    start = td["observation", "state"].clone()
    td["action"] = torch.tensor(0)
    away = env.step(td)["next"]
    assert (away["observation", "state"][:3] - start[:3]).norm() > 0.05
    n_vla = len(vla.queried)
    away["action"] = torch.tensor(1)
    home = env.step(away)["next"]
    home["action"] = torch.tensor(1)
    home = env.step(home)["next"]
    assert len(vla.queried) == n_vla  # the VLA was never asked
    assert (home["observation", "state"][:3] - start[:3]).norm() < 0.015
    assert home["observation", "state"][7] > 0.07  # gripper open, as at the start


def test_reset_home_phrasings():
    assert all(map(is_reset_home, ["reset to home", "Reset to home.", "go home", "return to home", "reset the arm to home"]))
    assert not any(map(is_reset_home, ["pick up the red cube", "move left", "home run"]))
    with pytest.raises(RuntimeError):
        ResetHomeController().act(torch.zeros(1, 8), torch.zeros(1, 1, 12), ["reset to home"])


def test_bad_arguments():
    with pytest.raises(ValueError):
        VLATransform(SkillVLA(), [], high_level_step=5)
    with pytest.raises(ValueError):
        VLATransform(SkillVLA(), ["a"], high_level_step=0)


def test_initial_noise_in_the_input_reaches_every_query_of_the_decision(base):
    vla = RecordingVLA(chunk_size=10)
    env = make(base, vla, ["move forward"], high_level_step=10, policy_chunk_size=5)
    td = env.reset()
    td["action"] = torch.tensor(0)
    td["vla_noise"] = torch.full((10, 7), 0.25)
    env.step(td)
    assert len(vla.noises) == 2 and all(torch.equal(n, torch.full((1, 10, 7), 0.25)) for n in vla.noises)
    vla.noises.clear()
    td = env.reset()
    td["action"] = torch.tensor(0)
    env.step(td)
    assert vla.noises == [None, None]  # no noise given: the VLA samples its own
