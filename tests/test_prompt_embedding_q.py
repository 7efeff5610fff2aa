"""The prompt-embedding Q head (outer_policy.q_head=prompt_embedding): Q(s, e(l)) over cached prompts.

Its output is the one-hot head's ([*B, k], one value per slot) so the loss and the actor are
unchanged; unlike the one-hot head, what it learns about a prompt carries to a paraphrase that
joins the cache after training.
"""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.objectives import SoftUpdate

from sarl_torchrl.modules.q_network import FEATURES_KEY, make_semantic_q
from sarl_torchrl.objectives import SemanticSoftQLoss

TRAINED = ["pick up the red cube", "open the gripper", "move left", "move right"]
FEAT = 10  # the state encoder's feature size with one object row


def _loss(head_kind: str, cache: list[str]):
    encoder = TensorDictModule(nn.Identity(), in_keys=[("observation", "x")], out_keys=[FEATURES_KEY])
    state_encoder, head = make_semantic_q(
        len(cache), obs="state", num_objects=1, hidden_dims=[64, 64], q_head=head_kind, prompts=cache
    )
    assert state_encoder.module.out_dim == FEAT  # the heads read the state encoder's features; here they are given directly
    return SemanticSoftQLoss(encoder, head, num_qs=2, softmax_temp=0.1, gamma=0.9, critic_reduction="mean")


def _bandit(k: int, b: int = 64):
    """One state; slot 0 pays 1, slots 1-3 pay 0; every episode ends there."""
    a = torch.arange(b) % 4
    return TensorDict(
        {
            "observation": {"x": torch.ones(b, FEAT)},
            "action": a,
            "next": {
                "observation": {"x": torch.ones(b, FEAT)},
                "reward": (a == 0).float().unsqueeze(-1),
                "terminated": torch.ones(b, 1, dtype=torch.bool),
                "done": torch.ones(b, 1, dtype=torch.bool),
                "action_mask": torch.ones(b, k, dtype=torch.bool),
            },
        },
        [b],
    )


def _train(loss, td, steps=400):
    torch.manual_seed(0)
    opt = torch.optim.Adam(loss.parameters(), lr=3e-3)
    upd = SoftUpdate(loss, tau=0.05)
    for _ in range(steps):
        out = loss(td.clone())
        opt.zero_grad()
        out["loss_qvalue"].backward()
        opt.step()
        upd.step()


def _q(loss):
    return loss.action_values(TensorDict({"observation": {"x": torch.ones(1, FEAT)}}, [1])).mean(0)[0]


def test_learned_values_carry_to_a_paraphrase_that_joins_late():
    torch.manual_seed(0)
    cache = TRAINED + ["", ""]
    loss = _loss("prompt_embedding", cache)
    _train(loss, _bandit(len(cache)))
    q = _q(loss)
    assert q[0].item() == pytest.approx(1.0, abs=0.05) and q[1:4].abs().max().item() < 0.05  # it learned the bandit
    cache[4], cache[5] = "pick up the red block", "close the gripper"  # new prompts, never trained on
    q = _q(loss)
    assert q.shape == (6,)
    assert q[4].item() > 0.3, q  # the paraphrase of the paying prompt inherits much of its value (measured: 0.49)
    assert q[4].item() > q[5].item() + 0.3, q


def test_the_one_hot_head_cannot_generalize_to_a_late_slot():
    torch.manual_seed(0)
    cache = TRAINED + ["", ""]
    loss = _loss("one_hot", cache)
    _train(loss, _bandit(len(cache)))
    cache[4] = "pick up the red block"
    q = _q(loss)
    assert q[0].item() == pytest.approx(1.0, abs=0.05)
    assert q[4].item() < 0.5, q  # an untrained slot keeps whatever it had: the paraphrase learned nothing


def test_checkpoint_round_trip_and_bad_settings():
    cache = TRAINED + ["", ""]
    loss = _loss("prompt_embedding", cache)
    before = _q(loss)
    again = _loss("prompt_embedding", list(cache))
    again.load_state_dict(loss.state_dict())  # the table is rebuilt from the cache, not stored
    assert torch.equal(_q(again), before)
    with pytest.raises(ValueError, match="prompts"):
        make_semantic_q(4, obs="state", num_objects=1, q_head="prompt_embedding")
    with pytest.raises(ValueError, match="q_head"):
        make_semantic_q(4, obs="state", num_objects=1, q_head="bag_of_words")
