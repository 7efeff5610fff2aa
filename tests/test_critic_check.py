"""recipes/critic_check.py: returns-to-go by hand, and a critic trained on a bandit ranks by return."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded
from torchrl.objectives import SACLoss, SoftUpdate

from sarl_torchrl.modules.sac import make_sac_modules
from sarl_torchrl.recipes.critic_check import check, check_run, episode_starts, returns_to_go
from sarl_torchrl.transforms.noise import neutral_action


def test_returns_to_go_restart_at_each_episode_end():
    reward = torch.tensor([0.0, 1.0, 2.0, 5.0, 0.0])
    done = torch.tensor([False, False, True, False, True])
    rtg = returns_to_go(reward, done, gamma=0.5)
    # episode 1: 0 + .5 * (1 + .5 * 2) = 1.0, 1 + .5 * 2 = 2, 2; episode 2: 5 + .5 * 0 = 5, 0
    assert torch.allclose(rtg, torch.tensor([1.0, 2.0, 2.0, 5.0, 0.0]))
    assert episode_starts(done).tolist() == [True, False, False, True, False]


def _obs(b):
    state = torch.zeros(b, 8)
    state[:, :3] = torch.rand(b, 3) * 0.2
    objects = torch.zeros(b, 2, 12)
    objects[:, :, :3] = torch.rand(b, 2, 3) * 0.2
    return {("observation", "state"): state, ("observation", "objects"): objects}


def _bandit(n):
    """One-step episodes; reward = action (1-d): a critic that learned it ranks by return."""
    td = TensorDict(_obs(n), [n])
    td["action"] = torch.rand(n, 1) * 2 - 1
    td["next"] = TensorDict(
        {
            **_obs(n),
            "reward": td["action"].clone(),
            "done": torch.ones(n, 1, dtype=torch.bool),
            "terminated": torch.ones(n, 1, dtype=torch.bool),
        },
        [n],
    )
    return td


def _loss(alpha):
    actor, q = make_sac_modules(1, num_objects=2, hidden_dims=(32, 32))
    loss = SACLoss(
        actor,
        q,
        num_qvalue_nets=2,
        loss_function="l2",
        target_entropy=-0.5,
        alpha_init=alpha,
        action_spec=Bounded(-1.0, 1.0, shape=(1,)),
    )
    loss.make_value_estimator(gamma=0.5)
    return actor, loss


def _train(loss, data, params, losses, steps=300):
    """``steps`` Adam steps (lr 3e-3) of the summed ``losses`` on batches of 64, with a soft target update."""
    opt = torch.optim.Adam(params, lr=3e-3)
    up = SoftUpdate(loss, tau=0.1)
    for _ in range(steps):
        out = loss(data[torch.randint(0, data.shape[0], (64,))])
        opt.zero_grad()
        sum(out[k] for k in losses).backward()
        opt.step()
        up.step()


def test_a_trained_critic_correlates_with_return_and_an_untrained_one_need_not():
    torch.manual_seed(0)
    actor, loss = _loss(alpha=0.01)
    data = _bandit(200)
    before = check(loss, actor, data, gamma=0.5)
    _train(loss, data, loss.qvalue_network_params.values(True, True), ["loss_qvalue"])
    after = check(loss, actor, data, gamma=0.5)
    assert after["transitions"] == 200 and after["episodes"] == 200
    assert after["corr_q_vs_return_to_go"] > 0.9
    assert abs(before["corr_q_vs_return_to_go"]) < after["corr_q_vs_return_to_go"]
    assert after["return_to_go_mean"] == pytest.approx(float(data["next", "reward"].mean()), abs=1e-5)
    # the backed-up entropy estimate scales with alpha and 1 / (1 - gamma)
    assert after["entropy_bonus_in_q_estimate"] == pytest.approx(
        after["alpha"] * after["policy_entropy_estimate"] / 0.5, rel=1e-5
    )


def test_the_neutral_action_is_the_one_scaled_to_zero():
    assert neutral_action([-1.0, 1.0]) == 0.0 and neutral_action([-0.1, 0.1]) == 0.0
    assert neutral_action([0.0, 2.0]) == -1.0 and neutral_action([-3.0, 1.0]) == pytest.approx(0.5)
    assert neutral_action([1.0, 2.0]) is None  # no action leaves the VLA alone


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_critics_prefer_the_actor_mode_only_where_it_earns_more_than_the_neutral_action(sign):
    """Bandit, reward = sign * action: a trained actor heads for sign, and the critics rank it above 0."""
    torch.manual_seed(0)
    actor, loss = _loss(alpha=0.01)
    data = _bandit(200)
    data["next", "reward"] = sign * data["action"]
    _train(loss, data, loss.parameters(), ["loss_qvalue", "loss_actor"])
    r = check(loss, actor, data, gamma=0.5, neutral=0.0)
    assert r["actor_mode_abs_mean"] > 0.5
    assert r["q_min_at_actor_mode_mean"] > r["q_min_at_neutral_action_mean"] + 0.3
    assert r["fraction_of_states_preferring_actor_mode"] > 0.9
    assert abs(r["q_min_at_neutral_action_mean"]) < 0.2  # the neutral action earns 0 here
    dist = (data["action"] - 0.0).norm(dim=-1)
    assert r["stored_action_distance_to_neutral_min"] == pytest.approx(float(dist.min()))
    assert r["stored_action_distance_to_neutral_mean"] == pytest.approx(float(dist.mean()))
    assert r["actor_mode_distance_to_neutral_mean"] == pytest.approx(r["actor_mode_abs_mean"], rel=1e-5)  # 1-d
    assert "q_min_at_neutral_action_mean" not in check(loss, actor, data, gamma=0.5, neutral=None)


def test_check_run_refuses_other_methods_and_missing_checkpoints(tmp_path):
    import json

    (tmp_path / "summary.json").write_text(json.dumps({"method": "sarl"}))
    with pytest.raises(ValueError, match="dsrl / residual"):
        check_run(tmp_path)
    from sarl_torchrl.utils.run_dir import RunDirError

    (tmp_path / "summary.json").write_text(json.dumps({"method": "dsrl"}))
    (tmp_path / "run.json").write_text(json.dumps({"config": {"method": "dsrl"}}))
    with pytest.raises(RunDirError, match="state.pt is missing"):
        check_run(tmp_path)
