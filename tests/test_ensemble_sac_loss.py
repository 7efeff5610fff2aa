"""objectives/ensemble_sac.py: EnsembleSACLoss is the stock SACLoss at (min, entropy backed up), and a
hand computation of the mean / no-entropy target and actor loss otherwise."""

import pytest
import torch
from torchrl.data import Bounded
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import SACLoss
from torchrl.objectives.sac import compute_rsample_log_prob

from sarl_torchrl.modules.sac import make_sac_modules
from sarl_torchrl.objectives import EnsembleSACLoss
from tests.sac_batches import sac_batch

B, N, DIM, E, GAMMA, ALPHA = 12, 3, 4, 3, 0.9, 0.5


def _batch():
    return sac_batch(B, N, DIM)


def _loss(cls=EnsembleSACLoss, **kw):
    torch.manual_seed(0)
    actor, q = make_sac_modules(DIM, num_objects=N, hidden_dims=(16, 16))
    loss = cls(actor, q, num_qvalue_nets=E, alpha_init=ALPHA, target_entropy=-2.0, action_spec=Bounded(-1.0, 1.0, (DIM,)), **kw)
    loss.make_value_estimator(gamma=GAMMA)
    return loss


def _q_all(loss, td, params):
    """[E, B] critic values of (td's observation, td's action), each critic with its own weights."""
    out = []
    for i in range(E):
        with params[i].to_module(loss.qvalue_network):
            out.append(loss.qvalue_network(td.clone()).get("state_action_value").squeeze(-1))
    return torch.stack(out)


def _next_action(loss, td, seed):
    torch.manual_seed(seed)
    with set_exploration_type(ExplorationType.RANDOM), loss.actor_network_params.to_module(loss.actor_network):
        return compute_rsample_log_prob(loss.actor_network.get_dist(td.get("next").clone()))


def test_the_own_target_at_stock_settings_is_the_stock_target():
    """The subclass's own backup (what mean / no-entropy runs use) at min with the entropy backed up equals
    TorchRL's: the same sample, reduction, entropy term and TD(0) estimate."""
    batch, loss = _batch(), _loss()
    torch.manual_seed(11)
    stock = loss._compute_target_v2(batch.clone())
    torch.manual_seed(11)
    torch.testing.assert_close(loss._target(batch.clone()), stock, rtol=1e-6, atol=1e-6)


def test_min_with_entropy_is_the_stock_loss_number_for_number():
    batch = _batch()
    outs = []
    for cls in (SACLoss, EnsembleSACLoss):
        loss = _loss(cls)
        torch.manual_seed(5)
        outs.append(loss(batch.clone()))
    for k in ("loss_actor", "loss_qvalue", "loss_alpha"):
        assert torch.equal(outs[0][k], outs[1][k]), k


@pytest.mark.parametrize("reduction,entropy", [("mean", False), ("mean", True), ("min", False)])
def test_target_is_the_hand_computed_backup(reduction, entropy):
    batch = _batch()
    loss = _loss(critic_reduction=reduction, backup_entropy=entropy)
    torch.manual_seed(7)
    target = loss._compute_target_v2(batch.clone())
    a_next, logp = _next_action(loss, batch, 7)
    nxt = batch.get("next").clone().set("action", a_next)
    q = _q_all(loss, nxt, loss.target_qvalue_network_params)
    v = q.mean(0) if reduction == "mean" else q.min(0).values
    if entropy:
        v = v - ALPHA * logp.reshape(v.shape)
    not_term = (~batch.get(("next", "terminated")).squeeze(-1)).float()
    hand = batch.get(("next", "reward")).squeeze(-1) + GAMMA * not_term * v
    torch.testing.assert_close(target, hand, rtol=1e-5, atol=1e-5)
    stock = _loss()
    torch.manual_seed(7)
    assert not torch.allclose(stock._compute_target_v2(batch.clone()), hand, atol=1e-4)  # the choice changes the target


def test_mean_actor_loss_is_the_hand_computed_one():
    batch = _batch()
    loss = _loss(critic_reduction="mean", backup_entropy=False)
    torch.manual_seed(3)
    got, _ = loss.actor_loss(batch.clone())
    torch.manual_seed(3)
    with set_exploration_type(ExplorationType.RANDOM), loss.actor_network_params.to_module(loss.actor_network):
        a, logp = compute_rsample_log_prob(loss.actor_network.get_dist(batch.clone()))
    q = _q_all(loss, batch.clone().set("action", a), loss.qvalue_network_params)
    torch.testing.assert_close(got, (ALPHA * logp - q.mean(0)).mean(), rtol=1e-5, atol=1e-5)
    torch.manual_seed(3)
    assert not torch.allclose(_loss().actor_loss(batch.clone())[0], got)  # min over critics differs


def test_bad_reduction_is_refused():
    with pytest.raises(ValueError, match="critic_reduction"):
        _loss(critic_reduction="max")
