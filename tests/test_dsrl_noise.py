"""DSRLNoise: the outer action is the VLA's initial noise, the prompt the fixed instruction."""

import pytest
import torch
from torchrl.envs import Compose, RewardSum, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs

from sarl_torchrl.envs.maniskill import ManiSkillEnv
from sarl_torchrl.transforms.noise import DSRLNoise, scale_to_range
from sarl_torchrl.transforms.vla import VLATransform
from sarl_torchrl.vla import SkillVLA
from sarl_torchrl.vla.base import VLA

TASK = "SARL-PlaceCubeOnPlate-v2"


class NoiseEcho(VLA):
    """A 'generative' VLA whose chunk is 0.1 x its initial noise; records what it was given."""

    def __init__(self):
        super().__init__(chunk_size=10, noise_shape=(10, 7))
        self.noises, self.prompts = [], []

    def act(self, state, objects, prompts, noise=None, image=None):
        assert noise is not None, "DSRL must hand the VLA its noise"
        self.noises.append(noise.clone())
        self.prompts.append(list(prompts))
        return 0.1 * noise


@pytest.fixture
def base():
    env = ManiSkillEnv(TASK)
    yield env
    env.close()


def make(base, vla, **kw):
    dsrl = DSRLNoise(vla.noise_shape, **kw)
    return TransformedEnv(
        base,
        Compose(VLATransform(vla, base.instruction, high_level_step=10, policy_chunk_size=10), dsrl, StepCounter(), RewardSum()),
    ), dsrl


@pytest.mark.parametrize("mode,dim", [("repeated", 7), ("full", 70)])
def test_specs_and_action_dims(base, mode, dim):
    env, dsrl = make(base, NoiseEcho(), mode=mode)
    check_env_specs(env)
    assert env.action_spec.shape == (dim,) and dsrl.action_dim == dim
    assert float(env.action_spec.space.low.min()) == -1.0 and float(env.action_spec.space.high.max()) == 1.0


def test_scale_to_range_hand_values():
    a = torch.tensor([-1.0, 0.0, 1.0, 3.0])
    assert scale_to_range(a, -0.1, 0.1).tolist() == pytest.approx([-0.1, 0.0, 0.1, 0.1])
    assert scale_to_range(a, 0.0, 2.0).tolist() == pytest.approx([0.0, 1.0, 2.0, 2.0])


def test_repeated_noise_reaches_the_vla_and_drives_the_chunk(base):
    vla = NoiseEcho()
    env, _ = make(base, vla, mode="repeated", action_magnitude=1.5)
    td = env.reset()
    a = torch.linspace(-1, 1, 7)
    td["action"] = a
    out = env.step(td)
    noise = vla.noises[-1][0]
    assert noise.shape == (10, 7)
    assert torch.allclose(noise, (1.5 * a).expand(10, 7), atol=1e-6)  # one row, repeated over the chunk
    assert vla.prompts[-1] == [base.instruction]  # the prompt is fixed to the task's
    assert int(out["next", "base_steps"]) == 10 and len(vla.noises) == 1  # one chunk per decision


def test_full_noise_is_the_whole_chunk(base):
    vla = NoiseEcho()
    env, _ = make(base, vla, mode="full")
    td = env.reset()
    a = torch.linspace(-1, 1, 70)
    td["action"] = a
    env.step(td)
    assert torch.allclose(vla.noises[-1][0], a.reshape(10, 7), atol=1e-6)


def test_same_noise_same_flow_chunk_and_rollout():
    from sarl_torchrl.vla.flow import FlowVLA

    runs = []
    for vla_seed in (0, 1):  # the VLA's own RNG must not matter when the noise is given
        base = ManiSkillEnv(TASK)
        env, _ = make(base, FlowVLA.load(seed=vla_seed))
        env.set_seed(3)
        td = env.reset()
        td["action"] = torch.full((7,), 0.3)
        runs.append(env.step(td)["next", "observation", "state"])
        env.close()
    assert torch.equal(runs[0], runs[1])
    flow = FlowVLA.load(seed=0)
    state, objects = torch.zeros(2, 8), torch.zeros(2, 2, 12)
    n1, n2 = torch.randn(1, 10, 7).expand(2, 10, 7), torch.randn(2, 10, 7)
    c = flow.act(state, objects, ["lift up"] * 2, noise=n1)
    # Equal up to float rounding: BLAS need not round two rows of one batch alike (on this AVX2
    # EPYC they differ by ~2e-7); different noise moves the chunk by orders of magnitude more.
    torch.testing.assert_close(c[0], c[1], rtol=0, atol=1e-5)
    assert not torch.allclose(
        flow.act(state, objects, ["lift up"] * 2, noise=n2)[0], flow.act(state, objects, ["lift up"] * 2, noise=n2)[1]
    )


def test_bad_inputs_are_errors(base):
    with pytest.raises(ValueError, match="noise"):
        DSRLNoise(SkillVLA().noise_shape)
    with pytest.raises(ValueError, match="mode"):
        DSRLNoise((10, 7), mode="half")
    with pytest.raises(ValueError, match="action_range"):
        DSRLNoise((10, 7), action_range=(1.0, -1.0))
    with pytest.raises(TypeError, match="one fixed prompt"):  # a prompt-choosing VLATransform
        _ = TransformedEnv(base, Compose(VLATransform(NoiseEcho(), high_level_step=10), DSRLNoise((10, 7)))).action_spec
    with pytest.raises(ValueError, match="dims"):
        DSRLNoise((10, 7)).noise(torch.zeros(5))
