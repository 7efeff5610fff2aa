"""modules/warmup.py: the steering baselines' warm-up actions, as the VLA noise / correction they become."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import RandomPolicy
from torchrl.data import Bounded

from sarl_torchrl.modules.warmup import GaussianAction, warmup_policy
from sarl_torchrl.transforms.noise import DSRLNoise, scale_to_range

SPEC = Bounded(-1.0, 1.0, (2, 7))  # two env workers, 7-d repeated noise


@pytest.mark.parametrize("action_range,magnitude", [((-1.0, 1.0), 1.0), ((-1.0, 1.0), 1.5), ((-2.0, 1.0), 2.0)])
def test_dsrl_gaussian_warmup_is_the_base_noise_clipped_to_the_box(action_range, magnitude):
    policy = warmup_policy("gaussian", "dsrl", SPEC, action_range, magnitude)
    assert isinstance(policy, GaussianAction)
    torch.manual_seed(3)
    a = policy(TensorDict({}, [2])).get("action")
    torch.manual_seed(3)
    z = torch.randn(2, 7)
    noise = DSRLNoise((10, 7), action_range=action_range, action_magnitude=magnitude).noise(a)
    low, high = (magnitude * x for x in action_range)
    torch.testing.assert_close(noise[:, 0], z.clamp(low, high), rtol=1e-5, atol=1e-5)
    assert a.abs().max() <= 1.0


def test_residual_gaussian_warmup_centres_on_zero_correction():
    policy = warmup_policy("gaussian", "residual", SPEC, (-0.1, 0.1))
    torch.manual_seed(0)
    a = torch.cat([policy(TensorDict({}, [2])).get("action") for _ in range(2000)])
    corr = scale_to_range(a, -0.1, 0.1)
    assert abs(float(corr.mean())) < 2e-3 and 0.06 < float(corr.std()) < 0.08  # N(0, 0.1^2) clipped to +-0.1: std ~0.066


@pytest.mark.parametrize("method,action_range", [("dsrl", (-1.0, 1.0)), ("residual", (-0.1, 0.1)), ("residual", (-0.2, 0.1))])
def test_base_warmup_leaves_the_base_unchanged(method, action_range):
    a = warmup_policy("base", method, SPEC, action_range).forward(TensorDict({}, [2])).get("action")
    torch.testing.assert_close(scale_to_range(a, *action_range), torch.zeros(2, 7), rtol=0, atol=1e-7)


def test_uniform_is_torchrls_random_policy_and_bad_values_are_refused():
    assert isinstance(warmup_policy("uniform", "dsrl", SPEC, (-1.0, 1.0)), RandomPolicy)
    with pytest.raises(ValueError, match="train.warmup"):
        warmup_policy("normal", "dsrl", SPEC, (-1.0, 1.0))
    with pytest.raises(ValueError, match="zero correction"):
        warmup_policy("base", "residual", SPEC, (0.1, 0.2))
