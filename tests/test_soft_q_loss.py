"""SemanticSoftQLoss: the target by hand, masking, the ensemble, and learning a tabular semantic MDP."""

import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.objectives import SoftUpdate

from sarl_torchrl.modules.q_network import FEATURES_KEY
from sarl_torchrl.objectives import SemanticSoftQLoss


def linear_loss(k=3, feat=2, num_qs=2, T=1.0, gamma=0.5, reduction="min"):
    encoder = TensorDictModule(nn.Identity(), in_keys=[("observation", "x")], out_keys=[FEATURES_KEY])
    head = TensorDictModule(nn.Linear(feat, k), in_keys=[FEATURES_KEY], out_keys=["action_value"])
    return SemanticSoftQLoss(encoder, head, num_qs=num_qs, softmax_temp=T, gamma=gamma, critic_reduction=reduction)


def set_biases(loss, online, target):
    """Zero weights, per-member biases: Q_i(s, .) = bias_i for every s."""
    p, tp = loss.qvalue_network_params, loss.target_qvalue_network_params
    with torch.no_grad():
        p["module", "weight"].zero_()
        tp["module", "weight"].zero_()
        p["module", "bias"].copy_(torch.tensor(online))
        tp["module", "bias"].copy_(torch.tensor(target))


def batch(action, reward, terminated, next_mask, b=1):
    return TensorDict(
        {
            "observation": {"x": torch.zeros(b, 2)},
            "action": torch.tensor(action),
            "next": {
                "observation": {"x": torch.zeros(b, 2)},
                "reward": torch.tensor(reward).reshape(b, 1),
                "terminated": torch.tensor(terminated).reshape(b, 1),
                "done": torch.tensor(terminated).reshape(b, 1),
                "action_mask": torch.tensor(next_mask),
            },
        },
        [b],
    )


def test_a_time_aware_loss_ends_the_backup_at_the_horizon_cut():
    # Transition 0 is cut by the horizon (done, not terminated), 1 is mid-episode.
    td = batch([0, 1], [0.5, 0.25], [False, False], [[True, True, False], [True, True, False]], b=2)
    td["next", "done"] = torch.tensor([[True], [False]])
    paper, aware = linear_loss(gamma=0.5), linear_loss(gamma=0.5)
    aware.set_keys(terminated="done")
    for loss in (paper, aware):
        set_biases(loss, online=[[1.0, 1.0, 0.0], [1.0, 1.0, 0.0]], target=[[2.0, 2.0, 0.0], [2.0, 2.0, 0.0]])
    y_paper, _ = paper.target(td)
    y_aware, _ = aware.target(td)
    assert y_paper.tolist() == pytest.approx([0.5 + 0.5 * 2.0, 0.25 + 0.5 * 2.0])  # the paper's: bootstraps through the cut
    assert y_aware.tolist() == pytest.approx([0.5, 0.25 + 0.5 * 2.0])  # the cut is terminal


def test_target_equals_a_hand_computation():
    loss = linear_loss(T=1.0, gamma=0.5, reduction="min")
    set_biases(loss, online=[[1.0, 2.0, 3.0], [3.0, 2.0, 5.0]], target=[[0.0, 1.0, 2.0], [1.0, 1.0, 1.0]])
    td = batch([0, 2], [0.25, 1.0], [False, True], [[True, False, True], [True, True, True]], b=2)
    y, v = loss.target(td)
    # online mean = [2, 2, 4]; env 0 mask {0, 2}: pi = softmax([2, 4]) ; Qbar = min = [0, 1, 1]
    p0, p2 = 1 / (1 + math.e**2), math.e**2 / (1 + math.e**2)
    v0 = p0 * 0.0 + p2 * 1.0
    assert v[0].item() == pytest.approx(v0, abs=1e-6)
    assert y[0].item() == pytest.approx(0.25 + 0.5 * v0, abs=1e-6)
    assert y[1].item() == pytest.approx(1.0, abs=1e-6)  # terminated: no bootstrap
    out = loss(td)
    # members' Q(s, a): env 0 a=0 -> [1, 3]; env 1 a=2 -> [3, 5]
    want = ((1 - y[0]) ** 2 + (3 - y[0]) ** 2 + (3 - y[1]) ** 2 + (5 - y[1]) ** 2) / 4
    assert out["loss_qvalue"].item() == pytest.approx(want.item(), rel=1e-5)
    # mean reduction of the target ensemble
    loss_mean = linear_loss(T=1.0, gamma=0.5, reduction="mean")
    set_biases(loss_mean, online=[[1.0, 2.0, 3.0], [3.0, 2.0, 5.0]], target=[[0.0, 1.0, 2.0], [1.0, 1.0, 1.0]])
    _, vm = loss_mean.target(td)
    assert vm[0].item() == pytest.approx(p0 * 0.5 + p2 * 1.5, abs=1e-6)


def test_masked_prompts_get_zero_probability_and_never_enter_v():
    loss = linear_loss(T=0.03)
    # Slot 1 is the best by far online and in the target, but it is not a candidate of s'.
    set_biases(loss, online=[[0.0, 100.0, 0.5], [0.0, 100.0, 0.5]], target=[[0.2, 1e6, 0.7], [0.2, 1e6, 0.7]])
    y, v = loss.target(batch([0], [0.0], [False], [[True, False, True]]))
    assert v.item() == pytest.approx(0.7, abs=1e-4)  # softmax(.5/.03 vs 0) ~ all on slot 2; slot 1 ignored
    with pytest.raises(ValueError, match="empty candidate mask"):
        loss.target(batch([0], [0.0], [False], [[False, False, False]]))


def test_bad_arguments():
    with pytest.raises(ValueError, match="critic_reduction"):
        linear_loss(reduction="max")
    with pytest.raises(ValueError):
        linear_loss(T=0.0)


def test_learns_a_tabular_semantic_mdp_to_its_optimum():
    """States s0 -> s1 -> goal. In s0 prompt 1 advances (others stay); in s1 prompt 2 succeeds
    (reward 1, terminal), prompt 3 fails (terminal, 0), others stay. Candidates: s0 {0, 1, 3},
    s1 {0, 2, 3}. gamma 0.9, T 0.01 (near-greedy): Q*(s1, 2) = 1, Q*(s0, 1) = 0.9, Q*(s1, 0) = 0.9,
    Q*(s0, 0) = Q*(s0, 3) = 0.81."""
    torch.manual_seed(0)
    k, gamma = 4, 0.9
    encoder = TensorDictModule(nn.Identity(), in_keys=[("observation", "x")], out_keys=[FEATURES_KEY])
    head = TensorDictModule(
        nn.Sequential(nn.Linear(2, 64), nn.ReLU(), nn.Linear(64, k)), in_keys=[FEATURES_KEY], out_keys=["action_value"]
    )
    loss = SemanticSoftQLoss(encoder, head, num_qs=4, softmax_temp=0.01, gamma=gamma, critic_reduction="mean")
    upd = SoftUpdate(loss, tau=0.05)
    opt = torch.optim.Adam(loss.parameters(), lr=3e-3)
    s = torch.eye(2)
    masks = torch.tensor([[1, 1, 0, 1], [1, 0, 1, 1]], dtype=torch.bool)
    rows = []
    for a in (0, 1, 3):
        nxt = 1 if a == 1 else 0
        rows.append((0, a, 0.0, False, nxt))
    for a in (0, 2, 3):
        rows.append((1, a, 1.0 if a == 2 else 0.0, a in (2, 3), 1))
    S = torch.stack([s[r[0]] for r in rows])
    A = torch.tensor([r[1] for r in rows])
    R = torch.tensor([[r[2]] for r in rows])
    D = torch.tensor([[r[3]] for r in rows])
    N = torch.stack([s[r[4]] for r in rows])
    M = torch.stack([masks[r[4]] for r in rows])
    td = TensorDict(
        {
            "observation": {"x": S},
            "action": A,
            "next": {"observation": {"x": N}, "reward": R, "terminated": D, "done": D, "action_mask": M},
        },
        [len(rows)],
    )
    for _ in range(3000):
        out = loss(td.clone())
        opt.zero_grad()
        out["loss_qvalue"].backward()
        opt.step()
        upd.step()
    q = loss.action_values(TensorDict({"observation": {"x": s}}, [2])).mean(0)
    assert q[1, 2].item() == pytest.approx(1.0, abs=0.03)
    assert q[0, 1].item() == pytest.approx(0.9, abs=0.03)
    assert q[1, 0].item() == pytest.approx(0.9, abs=0.03)
    assert q[0, 0].item() == pytest.approx(0.81, abs=0.03)
    assert q[1, 3].item() == pytest.approx(0.0, abs=0.03)
    # the greedy policy over each state's candidates is optimal
    assert torch.where(masks[0], q[0], -1e9).argmax().item() == 1
    assert torch.where(masks[1], q[1], -1e9).argmax().item() == 2


def test_dropout_heads_draw_their_own_masks_and_the_policy_reads_without_dropout():
    """sac.dropout_rate > 0: each critic of the vmapped ensemble draws its own mask in training;
    policy_values (what acting and evaluation read) is deterministic, and the loss stays in training mode."""
    encoder = TensorDictModule(nn.Identity(), in_keys=[("observation", "x")], out_keys=[FEATURES_KEY])
    head = TensorDictModule(nn.Sequential(nn.Dropout(0.5), nn.Linear(16, 3)), in_keys=[FEATURES_KEY], out_keys=["action_value"])
    loss = SemanticSoftQLoss(encoder, head, num_qs=4, softmax_temp=1.0, gamma=0.5)
    assert loss.vmap_randomness == "different"
    with torch.no_grad():  # identical critics: any difference between them is their dropout masks
        loss.qvalue_network_params["module", "1", "weight"].copy_(torch.ones(4, 3, 16))
    td = TensorDict({"observation": {"x": torch.ones(8, 16)}}, [8])
    q = loss.action_values(td)
    assert q.shape == (4, 8, 3) and not torch.allclose(q[0], q[1])
    v1, v2 = loss.policy_values(td), loss.policy_values(td)
    assert torch.equal(v1, v2) and torch.allclose(
        v1, torch.full((8, 3), 16.0) + loss.qvalue_network_params["module", "1", "bias"].mean(0)
    )
    assert loss.training
    td = TensorDict(
        {
            "observation": {"x": torch.ones(8, 16)},
            "action": torch.zeros(8, dtype=torch.long),
            "next": {
                "observation": {"x": torch.ones(8, 16)},
                "reward": torch.ones(8, 1),
                "terminated": torch.zeros(8, 1, dtype=torch.bool),
                "done": torch.zeros(8, 1, dtype=torch.bool),
                "action_mask": torch.ones(8, 3, dtype=torch.bool),
            },
        },
        [8],
    )
    out = loss(td)
    out["loss_qvalue"].backward()
    assert torch.isfinite(out["loss_qvalue"])


class Recorded(nn.Linear):
    """A learned encoder that records each call's batch size and whether it built a graph."""

    calls: list

    def forward(self, x):
        self.calls.append((x.shape[0], torch.is_grad_enabled()))
        return super().forward(x)


def test_a_learned_encoder_runs_s_with_a_graph_and_s_next_without_and_gives_the_loss_by_hand():
    """A pixel-style encoder with parameters: s' only feeds the target's policy, so it goes through the online
    network without a graph (a backward over s' through a conv trunk would be wasted work)."""
    torch.manual_seed(0)
    lin = Recorded(2, 2)
    lin.calls = []
    enc = TensorDictModule(lin, in_keys=[("observation", "x")], out_keys=[FEATURES_KEY])
    head = TensorDictModule(nn.Linear(2, 3), in_keys=[FEATURES_KEY], out_keys=["action_value"])
    loss = SemanticSoftQLoss(enc, head, num_qs=2, softmax_temp=1.0, gamma=0.5)
    assert loss.encoder_has_params
    td = batch([0, 2], [0.25, 1.0], [False, False], [[True, False, True], [True, True, True]], b=2)
    td["observation", "x"] = torch.randn(2, 2)
    td["next", "observation", "x"] = torch.randn(2, 2)
    out = loss(td.clone())
    assert lin.calls == [(2, True), (2, False), (2, False)]  # s with a graph; s' online and s' target without
    q = loss.action_values(td)  # by hand: Q(s), and the target from the online and target networks at s'
    y, _ = loss.target(td)
    assert out["loss_qvalue"].item() == pytest.approx((q[:, [0, 1], [0, 2]] - y).pow(2).mean().item(), rel=1e-6)
