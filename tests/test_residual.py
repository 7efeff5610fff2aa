"""ResidualAction: VLA proposal in the observation, proposal + scaled correction executed."""

import pytest
import torch
from torchrl.envs import Compose, RewardSum, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs

from sarl_torchrl.envs.maniskill import ManiSkillEnv
from sarl_torchrl.transforms.residual import ResidualAction
from sarl_torchrl.transforms.vla import VLATransform
from sarl_torchrl.vla.base import CHUNK_KEY, VLA

TASK = "SARL-PlaceCubeOnPlate-v2"


class Fixed(VLA):
    """Always proposes the same chunk; counts its queries and records the prompts."""

    def __init__(self, value=0.5):
        super().__init__(chunk_size=10)
        self.value, self.prompts = value, []

    def act(self, state, objects, prompts, noise=None, image=None):
        self.prompts.append(list(prompts))
        c = torch.full((state.shape[0], 10, 7), self.value)
        c[..., 6] = 1.0
        return c


class Recorder(ManiSkillEnv):
    """Records every base action it executes."""

    def _step(self, td):
        self.sent = getattr(self, "sent", []) + [td["action"].clone()]
        return super()._step(td)


@pytest.fixture
def base():
    env = Recorder(TASK)
    yield env
    env.close()


def make(base, vla, steps=10, rng=(-0.1, 0.1)):
    res = ResidualAction(vla, base.instruction, steps, action_range=rng)
    return TransformedEnv(
        base,
        Compose(
            VLATransform(vla, base.instruction, high_level_step=steps, policy_chunk_size=steps), res, StepCounter(), RewardSum()
        ),
    ), res


def test_specs_and_the_proposal_in_the_observation(base):
    env, res = make(base, Fixed())
    check_env_specs(env)
    assert env.action_spec.shape == (70,) and res.action_dim == 70
    td = env.reset()
    assert td[CHUNK_KEY].shape == (10, 7) and torch.allclose(td[CHUNK_KEY][:, 0], torch.full((10,), 0.5))


def test_executed_actions_are_proposal_plus_scaled_correction(base):
    vla = Fixed(0.5)
    env, _ = make(base, vla)
    td = env.reset()
    a = torch.zeros(70)
    a[0::7] = 1.0  # +0.1 on x at every step
    a[1::7] = -1.0  # -0.1 on y
    td["action"] = a
    out = env.step(td)
    sent = torch.stack(base.sent)
    assert sent.shape == (10, 7) and int(out["next", "base_steps"]) == 10
    assert torch.allclose(sent[:, 0], torch.full((10,), 0.6)) and torch.allclose(sent[:, 1], torch.full((10,), 0.4))
    assert torch.allclose(sent[:, 2], torch.full((10,), 0.5))  # a = 0 -> no correction
    assert all(p == [base.instruction] for p in vla.prompts)  # always the task prompt
    assert out["next", CHUNK_KEY].shape == (10, 7)  # next decision's proposal


def test_the_sum_is_clamped_to_the_action_box(base):
    env, _ = make(base, Fixed(0.95), rng=(-0.5, 0.5))
    td = env.reset()
    td["action"] = torch.ones(70)
    env.step(td)
    assert float(torch.stack(base.sent).max()) <= 1.0


def test_bad_inputs_are_errors(base):
    with pytest.raises(ValueError, match="high_level_step"):
        ResidualAction(Fixed(), "x", 20)
    with pytest.raises(ValueError, match="action_range"):
        ResidualAction(Fixed(), "x", 10, action_range=(0.1, -0.1))
    with pytest.raises(ValueError, match="dims"):
        ResidualAction(Fixed(), "x", 10).correction(torch.zeros(7))
