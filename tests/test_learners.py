"""recipes/learners.py: the fast set-up (fused Adam, ForeachSoftUpdate) takes the plain set-up's steps.

Fused Adam orders its floating-point operations differently from the per-tensor loop, so the two
agree to float32 rounding (checked to 1e-5 relative over 4 steps), not bit for bit."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded
from torchrl.objectives import SACLoss, SoftUpdate

from sarl_torchrl.modules.q_network import make_semantic_q
from sarl_torchrl.modules.sac import make_sac_modules
from sarl_torchrl.recipes.learners import ForeachSoftUpdate, SACLearner, SoftQLearner
from sarl_torchrl.vla.base import CHUNK_KEY
from tests.sac_batches import sac_batch, sac_obs

B, N = 16, 3
SAC = dict(num_qs=3, gamma=0.9, tau=0.05, alpha_init=0.5, target_entropy=-1.0, actor_lr=1e-3, critic_lr=3e-3, temp_lr=3e-3)


def _obs(extra):
    return sac_obs(B, N, extra)


def _sac_batch(dim, extra):
    return sac_batch(B, N, dim, extra)


def _state(loss, optims):
    return {
        **{f"loss.{k}": v for k, v in loss.state_dict().items()},
        **{
            f"optim{i}.{k}.{n}": v
            for i, o in enumerate(optims)
            for k, s in o.state_dict()["state"].items()
            for n, v in s.items()
            if torch.is_tensor(v)
        },
    }


def _assert_same(a, b):
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=1e-5, atol=1e-6, msg=k)


@pytest.mark.parametrize("extra", [False, True])
def test_sac_learner_fast_steps_equal_the_plain_ones(extra):
    dim = 5
    runs = {}
    for fast in (False, True):
        torch.manual_seed(0)
        actor, q = make_sac_modules(dim, num_objects=N, hidden_dims=(32, 32), extra_keys={CHUNK_KEY: 70} if extra else None)
        learner = SACLearner(actor, q, action_spec=Bounded(-1.0, 1.0, (dim,)), fast=fast, **SAC)
        assert isinstance(learner.loss, SACLoss) and isinstance(learner.updater, SoftUpdate)
        assert isinstance(learner.updater, ForeachSoftUpdate) == fast
        torch.manual_seed(1)
        batches = [_sac_batch(dim, extra) for _ in range(4)]
        torch.manual_seed(2)
        outs = [learner.learn(b.clone()) for b in batches]
        runs[fast] = ([o.detach() for o in outs], _state(learner.loss, [learner.optim]))
    for o0, o1 in zip(runs[False][0], runs[True][0]):
        _assert_same(dict(o0.items()), dict(o1.items()))
    _assert_same(runs[False][1], runs[True][1])
    # the targets moved (the updater ran) and differ from the online critics
    state = runs[True][1]
    online = [k for k in state if k.startswith("loss.qvalue_network_params")]
    assert online and not all(torch.equal(state[k], state[k.replace("loss.", "loss.target_")]) for k in online)


def test_soft_q_learner_fast_steps_equal_the_plain_ones():
    k = 6
    runs = {}
    for fast in (False, True):
        torch.manual_seed(0)
        encoder, head = make_semantic_q(k, num_objects=N, hidden_dims=(32, 32))
        learner = SoftQLearner(
            encoder, head, num_qs=3, softmax_temp=0.1, gamma=0.9, critic_reduction="min", tau=0.05, lr=3e-3, fast=fast
        )
        torch.manual_seed(1)
        batches = []
        for _ in range(4):
            td = TensorDict(
                {
                    **_obs(False),
                    "action": torch.randint(0, k, (B,)),
                    "action_mask": torch.ones(B, k, dtype=torch.bool),
                    "next": {
                        **_obs(False),
                        "action_mask": torch.rand(B, k) < 0.6,
                        "reward": torch.randn(B, 1),
                        "done": torch.zeros(B, 1, dtype=torch.bool),
                        "terminated": torch.ones(B, 1, dtype=torch.bool),
                    },
                },
                [B],
            )
            td["next", "action_mask"][:, 0] = True
            batches.append(td)
        outs = [learner.learn(b.clone())["loss_qvalue"].detach() for b in batches]
        runs[fast] = (outs, _state(learner.loss, [learner.optim]))
    _assert_same(dict(enumerate(runs[False][0])), dict(enumerate(runs[True][0])))
    _assert_same(runs[False][1], runs[True][1])


def test_a_compiled_pixel_trunk_learns_what_the_eager_one_learns():
    """``sac.compile=true``: the conv trunk under ``nn.Module.compile`` (needs a C++ compiler) gives the eager
    trunk's losses and weights to float rounding, and keeps its state-dict keys (checkpoints load either way)."""
    k, b = 6, 8
    runs = {}
    for compiled in (False, True):
        torch.manual_seed(0)
        encoder, head = make_semantic_q(
            k, obs="pixels", image_size=16, cnn_features=(8, 8), cnn_strides=(2, 2), hidden_dims=(32,)
        )
        if compiled:
            encoder.module.compile()
        learner = SoftQLearner(encoder, head, num_qs=2, softmax_temp=0.1, gamma=0.9, critic_reduction="min", tau=0.05, lr=3e-3)
        torch.manual_seed(1)

        def obs():
            return {
                "observation": {"state": torch.randn(b, 8), "image": torch.randint(0, 256, (b, 3, 16, 16), dtype=torch.uint8)}
            }

        mask = torch.ones(b, k, dtype=torch.bool)
        td = TensorDict(
            {**obs(), "action": torch.randint(0, k, (b,)), "action_mask": mask,
             "next": {**obs(), "action_mask": mask, "reward": torch.randn(b, 1), "done": torch.zeros(b, 1, dtype=torch.bool),
                      "terminated": torch.zeros(b, 1, dtype=torch.bool)}},
            [b],
        )  # fmt: skip
        frames = torch._dynamo.utils.counters["frames"]["ok"]
        losses = [learner.learn(td.clone())["loss_qvalue"].item() for _ in range(3)]
        assert (torch._dynamo.utils.counters["frames"]["ok"] > frames) == compiled  # the trunk ran compiled (or not)
        runs[compiled] = (losses, learner.loss.state_dict())
    assert runs[True][0] == pytest.approx(runs[False][0], rel=1e-4)
    assert runs[True][1].keys() == runs[False][1].keys()
    assert all(torch.allclose(runs[True][1][n], runs[False][1][n], atol=1e-4) for n in runs[False][1].keys())
