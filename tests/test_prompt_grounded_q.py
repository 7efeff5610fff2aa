"""The prompt-grounded Q head (outer_policy.q_head=prompt_grounded).

Each prompt is tied, through frozen MiniLM cosines, to the scene objects its words name; one MLP
shared by every prompt reads the named object's geometry. So what is learned about "the named
cube is the leftmost one" from "pick up the red cube" carries to "pick up the blue cube".
"""

import pytest
import torch
from tensordict import TensorDict

from sarl_torchrl.modules.q_network import PromptGroundedHead, make_semantic_q
from sarl_torchrl.objectives import SemanticSoftQLoss

NAMES = ("red_cube", "green_cube", "blue_cube", "bin")
PICKS = ["pick up the red cube", "pick up the green cube", "pick up the blue cube"]


def _state(pos: torch.Tensor) -> TensorDict:
    """Observations with the TCP at the origin and object positions ``pos`` [B, n, 3]."""
    b, n = pos.shape[:2]
    objects = torch.zeros(b, n, 12)
    objects[..., :3] = pos
    return TensorDict({"state": torch.zeros(b, 8), "objects": objects}, [b])


def _loss(q_head: str, cache: list[str], names=NAMES[:3]):
    encoder, head = make_semantic_q(
        len(cache),
        obs="state",
        num_objects=len(names),
        hidden_dims=[64, 64],
        q_head=q_head,
        prompts=cache,
        object_names=names,
    )
    return SemanticSoftQLoss(encoder, head, num_qs=2, softmax_temp=0.1, gamma=0.9, critic_reduction="mean")


def test_prompts_are_grounded_to_the_objects_they_name():
    cache = [*PICKS, "put it in the bin", "move left", ""]
    _, head = make_semantic_q(
        len(cache),
        obs="state",
        num_objects=4,
        hidden_dims=[32, 32],
        q_head="prompt_grounded",
        prompts=cache,
        object_names=NAMES,
    )
    net: PromptGroundedHead = head.module
    net.prepare()
    w = net.weights
    assert w.shape == (6, 5)
    for i in range(3):
        assert w[i, i] > 0.9, w[i]  # each pick on its own cube (measured 0.95)
    assert w[3, 3] > 0.7, w[3]  # the bin
    assert w[4, 4] > 0.9, w[4]  # "move left" names no object
    assert torch.equal(w[5], torch.zeros(5))  # a free slot grounds to nothing
    assert torch.allclose(w[:5].sum(-1), torch.ones(5))


def test_object_features_by_hand():
    cache = ["pick up the red cube"]
    encoder, head = make_semantic_q(
        1, obs="state", num_objects=4, hidden_dims=[32, 32], q_head="prompt_grounded", prompts=cache, object_names=NAMES
    )
    pos = torch.tensor([[[0.0, -0.1, 0.02], [0.0, 0.05, 0.02], [0.1, 0.2, 0.06], [0.3, 0.0, 0.0]]])
    td = TensorDict({"observation": _state(pos)}, [1])
    f = head.module.object_features(encoder(td)["q_features"])[0]
    assert f.shape == (5, 13)
    scale = 10.0  # the state encoder's decimetres
    torch.testing.assert_close(f[0, :3], scale * pos[0, 0])
    torch.testing.assert_close(f[0, 3:6], scale * pos[0, 0])  # TCP at the origin: offset = position
    # red's offsets to the other cubes: (0, -0.15, 0) to green, (-0.1, -0.3, -0.04) to blue
    torch.testing.assert_close(f[0, 6:9], scale * torch.tensor([-0.1, -0.3, -0.04]))
    torch.testing.assert_close(f[0, 9:12], scale * torch.tensor([0.0, -0.15, 0.0]))
    assert torch.equal(f[3, 6:12], torch.zeros(6))  # the bin has no kin
    assert f[4, -1] == 1 and f[:4, -1].abs().sum() == 0 and f[4, :-1].abs().sum() == 0


def _leftmost_bandit(n_states: int, gen: torch.Generator):
    """States of 3 cubes at random; each state tries ONE random pick (as a SARL episode does); it pays 1
    if that cube is the leftmost (smallest y)."""
    pos = torch.rand(n_states, 3, 3, generator=gen) * torch.tensor([0.2, 0.4, 0.0]) + torch.tensor([0.0, -0.2, 0.02])
    a = torch.randint(3, (n_states,), generator=gen)
    leftmost = pos[..., 1].argmin(-1)
    k = len(PICKS)
    td = TensorDict(
        {
            "observation": _state(pos),
            "action": a,
            "next": {
                "observation": _state(pos),
                "reward": (a == leftmost).float().unsqueeze(-1),
                "terminated": torch.ones(n_states, 1, dtype=torch.bool),
                "done": torch.ones(n_states, 1, dtype=torch.bool),
                "action_mask": torch.ones(n_states, k, dtype=torch.bool),
            },
        },
        [n_states],
    )
    return td, pos, leftmost


def _held_out_accuracy(q_head: str, train: TensorDict, test_pos: torch.Tensor, test_leftmost: torch.Tensor) -> float:
    torch.manual_seed(0)
    cache = list(PICKS)
    loss = _loss(q_head, cache)
    opt = torch.optim.Adam(loss.parameters(), lr=3e-3)
    for _ in range(300):
        out = loss(train.clone())
        opt.zero_grad()
        out["loss_qvalue"].backward()
        opt.step()
    q = loss.action_values(TensorDict({"observation": _state(test_pos)}, [len(test_pos)])).mean(0)
    return (q.argmax(-1) == test_leftmost).float().mean().item()


@pytest.mark.parametrize("seed", [0, 1])
def test_what_one_colour_learns_carries_to_the_others(seed):
    """The Leftmost decision from 60 one-try states: the grounded head ranks held-out layouts far
    better than the paper's one-hot head, which must learn each colour's rule from its own third."""
    gen = torch.Generator().manual_seed(seed)
    train, _, _ = _leftmost_bandit(60, gen)
    _, test_pos, test_leftmost = _leftmost_bandit(300, gen)
    grounded = _held_out_accuracy("prompt_grounded", train, test_pos, test_leftmost)
    one_hot = _held_out_accuracy("one_hot", train, test_pos, test_leftmost)
    assert grounded > 0.85, (grounded, one_hot)
    assert grounded > one_hot + 0.07, (grounded, one_hot)  # measured: 0.957 vs 0.840, 0.947 vs 0.857


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="object_names"):
        make_semantic_q(4, obs="state", num_objects=3, q_head="prompt_grounded", prompts=[""] * 4)
    with pytest.raises(ValueError, match="geometry or relational"):
        make_semantic_q(
            4,
            obs="state",
            num_objects=3,
            q_head="prompt_grounded",
            prompts=[""] * 4,
            object_names=NAMES[:3],
            state_features="raw",
        )
