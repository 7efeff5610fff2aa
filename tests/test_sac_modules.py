"""modules/sac.py: the baselines' actor and critic, with TorchRL's SACLoss, learn a tiny problem."""

import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.data import Bounded
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import SACLoss, SoftUpdate

from sarl_torchrl.modules.q_network import mlp
from sarl_torchrl.modules.sac import FlatMLP, make_sac_modules
from sarl_torchrl.vla.base import CHUNK_KEY


def _obs(b, extra=False):
    state = torch.zeros(b, 8)
    state[:, :3] = torch.rand(b, 3) * 0.2
    objects = torch.zeros(b, 2, 12)
    objects[:, :, :3] = torch.rand(b, 2, 3) * 0.2
    d = {("observation", "state"): state, ("observation", "objects"): objects}
    if extra:
        d[CHUNK_KEY] = torch.randn(b, 10, 7)
    return d


def test_flat_mlp_is_the_sequential_it_was_made_from():
    torch.manual_seed(0)
    seq = mlp(11, (16, 16), 3, layer_norm=True, dropout=0.2)
    flat = FlatMLP(seq)
    assert [n for n, _ in flat.named_parameters()] == flat.parameter_names() and len(flat.parameter_names()) == 10
    assert all(p is q for p, q in zip(flat.parameters(), seq.parameters()))  # the same tensors, the same init
    x = torch.randn(7, 11)
    seq.eval(), flat.eval()
    assert torch.equal(flat(x), seq(x))
    seq.train(), flat.train()
    torch.manual_seed(1)
    a = seq(x)
    torch.manual_seed(1)
    assert torch.equal(flat(x), a)  # dropout draws the same mask
    with pytest.raises(TypeError, match="Tanh"):
        FlatMLP(nn.Sequential(nn.Linear(2, 2), nn.Tanh()))


def test_shapes_and_extra_inputs():
    actor, q = make_sac_modules(70, num_objects=2, extra_keys={CHUNK_KEY: 70})
    td = TensorDict(_obs(5, extra=True), [5])
    with torch.no_grad():
        actor(td)
    assert td["action"].shape == (5, 70) and float(td["action"].abs().max()) <= 1.0
    q(td)
    assert td["state_action_value"].shape == (5, 1)
    assert actor.module[0].module.features.out_dim == 4 + 6 * 2 + 70  # geometry + the proposal


def test_orthogonal_head_starts_the_policy_at_the_base():
    """actor_head_init=orthogonal (DSRL's pi0 code): tanh(loc) ~ 0 and scale ~ 1 for any observation;
    nn.Linear's default init does not (the policy starts off the base)."""
    td = TensorDict(_obs(256, extra=True), [256])
    td["observation", "state"] = torch.randn(256, 8) * 3
    stats = {}
    for init in ("default", "orthogonal"):
        torch.manual_seed(0)
        actor, _ = make_sac_modules(70, num_objects=2, extra_keys={CHUNK_KEY: 70}, actor_head_init=init)
        with torch.no_grad():
            out = actor.module[0](td.clone())
        stats[init] = (float(out["loc"].tanh().abs().max()), float((out["scale"] - 1).abs().max()))
    assert stats["orthogonal"][0] < 0.05 and stats["orthogonal"][1] < 0.05, stats
    assert stats["default"][0] > 0.1 or stats["default"][1] > 0.1, stats
    with pytest.raises(ValueError, match="actor_head_init"):
        make_sac_modules(7, num_objects=2, actor_head_init="zeros")


def test_sac_learns_a_contextual_bandit():
    """One-step problem: reward = -|a - a*(s)|^2 with a*(s) = the object's x offset from the TCP (x10)."""
    torch.manual_seed(0)
    actor, q = make_sac_modules(1, num_objects=2, hidden_dims=(64, 64))
    loss = SACLoss(
        actor,
        q,
        num_qvalue_nets=2,
        loss_function="l2",
        target_entropy=-1.0,
        alpha_init=0.1,
        action_spec=Bounded(-1.0, 1.0, shape=(1,)),
    )
    loss.make_value_estimator(gamma=0.9)
    opt = torch.optim.Adam(loss.parameters(), lr=3e-3)
    up = SoftUpdate(loss, tau=0.05)

    def best(td):
        o, s = td["observation", "objects"], td["observation", "state"]
        return (5.0 * (o[:, 0, 0] - s[:, 0])).clamp(-1, 1).unsqueeze(-1)

    def batch(n=128):
        td = TensorDict(_obs(n), [n])
        td["action"] = torch.rand(n, 1) * 2 - 1
        r = -((td["action"] - best(td)) ** 2)
        td["next"] = TensorDict(
            {
                **_obs(n),
                "reward": r,
                "done": torch.ones(n, 1, dtype=torch.bool),
                "terminated": torch.ones(n, 1, dtype=torch.bool),
            },
            [n],
        )
        return td

    def regret():
        td = TensorDict(_obs(256), [256])
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            a = actor(td)["action"]
        return float(((a - best(td)) ** 2).mean())

    before = regret()
    for _ in range(400):
        out = loss(batch())
        opt.zero_grad()
        (out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]).backward()
        opt.step()
        up.step()
    after = regret()
    assert after < 0.02 and after < before / 5, (before, after)
