"""Encoders, the Q head and the Boltzmann actor: shapes, the paper's CNN, masks respected."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from sarl_torchrl.modules import BoltzmannActor, PixelEncoder, StateEncoder, make_semantic_q
from sarl_torchrl.modules.actor import masked_softmax


def test_pixel_encoder_is_the_papers_cnn():
    enc = PixelEncoder(64, (32, 32, 32, 32), (2, 2, 2, 2), "VALID", 50, 8)
    convs = [m for m in enc.conv if isinstance(m, torch.nn.Conv2d)]
    assert [c.out_channels for c in convs] == [32] * 4 and all(c.stride == (2, 2) and c.padding == (0, 0) for c in convs)
    # 64 -> 31 -> 15 -> 7 -> 3 with 3x3 VALID stride-2 convolutions
    assert enc.trunk[0].in_features == 32 * 3 * 3 and enc.trunk[0].out_features == 50
    out = enc(torch.randint(0, 256, (5, 3, 64, 64), dtype=torch.uint8), torch.randn(5, 8))
    assert out.shape == (5, 58) and enc.out_dim == 58
    with pytest.raises(ValueError, match="padding"):
        PixelEncoder(padding="FULL")


def test_channels_last_is_the_same_network_and_the_random_shift_moves_each_image_within_its_pad():
    from sarl_torchrl.modules.encoders import RandomShift

    torch.manual_seed(0)
    nchw = PixelEncoder(channels_last=False)
    nhwc = PixelEncoder(channels_last=True)
    nhwc.load_state_dict(nchw.state_dict())
    img, state = torch.randint(0, 256, (6, 3, 64, 64), dtype=torch.uint8), torch.randn(6, 8)
    assert torch.allclose(nchw(img, state), nhwc(img, state), atol=1e-5)
    shift = RandomShift(4)
    x = torch.zeros(64, 1, 16, 16)
    x[:, :, 8, 8] = 1.0  # one bright pixel in the middle of every image
    moved = shift(x)
    assert moved.shape == x.shape and torch.equal(moved.sum((1, 2, 3)), torch.ones(64))  # moved, never lost or doubled
    where = moved.reshape(64, -1).argmax(-1)
    dy, dx = where // 16 - 8, where % 16 - 8
    assert dy.abs().max() <= 4 and dx.abs().max() <= 4 and len({(int(a), int(b)) for a, b in zip(dy, dx)}) > 10
    ramp = torch.arange(1.0, 17.0).view(1, 1, 1, 16).expand(64, 1, 16, 16)  # columns 1..16
    out = shift(ramp)
    for shifted in out:  # each image is the ramp shifted by dx in [-4, 4], its border column repeated
        dx = int(shifted[0, 0, 0]) - 1 if shifted[0, 0, 0] > 1 else int(shifted[0, 0, -1]) - 16
        assert torch.equal(shifted[0, 0], (torch.arange(16.0) + dx).clamp(0, 15) + 1)
        assert torch.equal(shifted[0, 0], shifted[0, -1])
    shift.eval()
    assert torch.equal(shift(x), x)  # the policy reads unshifted images
    with pytest.raises(ValueError, match="pad"):
        RandomShift(0)
    enc = PixelEncoder(shift_pad=4)
    enc.eval()
    assert torch.equal(enc(img, state), enc(img, state))


def test_state_encoder_and_heads():
    enc = StateEncoder(num_objects=3, features="raw")
    assert enc(torch.randn(4, 8), torch.randn(4, 3, 12)).shape == (4, 8 + 36)
    geo = StateEncoder(num_objects=3)
    state, objects = torch.zeros(1, 8), torch.zeros(1, 3, 12)
    state[0, :3] = torch.tensor([0.1, 0.0, 0.2])
    state[0, 7] = 0.04
    objects[0, 1, :3] = torch.tensor([0.1, 0.0, 0.05])
    f = geo(state, objects)[0]
    assert f.shape == (4 + 18,) and f[3].item() == pytest.approx(0.4)  # width in dm
    assert f[4 + 9 + 3 : 4 + 9 + 6].tolist() == pytest.approx([0.0, 0.0, -1.5])  # object 1 is 15 cm below the TCP
    with pytest.raises(ValueError, match="3 objects"):
        enc(torch.randn(4, 8), torch.randn(4, 2, 12))
    # relational: geometry, then the pairs (0,1), (0,2), (1,2) as pos_j - pos_i, in dm
    rel = StateEncoder(num_objects=3, features="relational")
    objects[0, 0, :3] = torch.tensor([0.1, 0.0, 0.01])  # object 1 stands 4 cm above object 0
    r = rel(state, objects)[0]
    assert r.shape == (4 + 18 + 9,) and rel.out_dim == 31
    assert torch.equal(r[:22], geo(state, objects)[0])
    assert r[22:25].tolist() == pytest.approx([0.0, 0.0, 0.4])
    assert r[25:28].tolist() == pytest.approx([-1.0, 0.0, -0.1]) and r[28:31].tolist() == pytest.approx([-1.0, 0.0, -0.5])
    with pytest.raises(ValueError, match="relational"):
        StateEncoder(num_objects=3, features="pairs")
    encoder, head = make_semantic_q(32, obs="state", num_objects=3)
    td = TensorDict({"observation": {"state": torch.randn(4, 8), "objects": torch.randn(4, 3, 12)}}, [4])
    assert head(encoder(td))["action_value"].shape == (4, 32)
    encoder, head = make_semantic_q(16, obs="pixels")
    td = TensorDict({"observation": {"state": torch.randn(2, 8), "image": torch.zeros(2, 3, 64, 64, dtype=torch.uint8)}}, [2])
    assert head(encoder(td))["action_value"].shape == (2, 16)
    with pytest.raises(ValueError):
        make_semantic_q(8, obs="lidar")


def test_time_left_is_appended_and_read_from_the_step_counter():
    encoder, head = make_semantic_q(8, obs="state", num_objects=3, decision_horizon=6)
    assert encoder.in_keys[-1] == "step_count"
    td = TensorDict(
        {
            "observation": {"state": torch.randn(4, 8), "objects": torch.randn(4, 3, 12)},
            "step_count": torch.tensor([[0], [3], [6], [9]]),
        },
        [4],
    )
    f = encoder(td)["q_features"]
    assert f.shape == (4, 4 + 18 + 1) and f[:, -1].tolist() == pytest.approx([1.0, 0.5, 0.0, 0.0])  # past the horizon: 0
    plain, _ = make_semantic_q(8, obs="state", num_objects=3)
    assert torch.equal(f[:, :-1], plain(td)["q_features"])  # the state features are untouched
    assert head(encoder(td))["action_value"].shape == (4, 8)
    encoder, head = make_semantic_q(16, obs="pixels", decision_horizon=4)
    td = TensorDict(
        {
            "observation": {"state": torch.randn(2, 8), "image": torch.zeros(2, 3, 64, 64, dtype=torch.uint8)},
            "step_count": torch.tensor([[1], [2]]),
        },
        [2],
    )
    assert encoder(td)["q_features"][:, -1].tolist() == pytest.approx([0.75, 0.5])
    assert head(encoder(td))["action_value"].shape == (2, 16)
    with pytest.raises(ValueError, match="decision_horizon"):
        make_semantic_q(8, obs="state", num_objects=3, decision_horizon=0)


def test_masked_softmax_and_actor_respect_the_mask():
    q = torch.tensor([[5.0, 0.0, 1.0, 9.0]])
    mask = torch.tensor([[False, True, True, False]])
    p = masked_softmax(q, mask, 1.0)
    assert p[0, 0] == 0 and p[0, 3] == 0 and p[0, 1:3].sum().item() == pytest.approx(1.0)
    actor = BoltzmannActor(lambda td: q.expand(td.batch_size[0], 4), temperature=1.0)
    td = TensorDict({"action_mask": mask.expand(2000, 4)}, [2000])
    a = actor(td)["action"]
    assert set(a.tolist()) == {1, 2}
    assert (a == 2).float().mean().item() == pytest.approx(p[0, 2].item(), abs=0.04)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        assert set(actor(td.clone())["action"].tolist()) == {2}
    uniform = BoltzmannActor(lambda td: q, temperature=1.0, uniform=True)
    u = uniform(TensorDict({"action_mask": mask.expand(2000, 4)}, [2000]))["action"]
    assert (u == 1).float().mean().item() == pytest.approx(0.5, abs=0.05)
    with pytest.raises(ValueError, match="empty"):
        masked_softmax(q, torch.zeros_like(mask), 1.0)
