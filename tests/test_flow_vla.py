"""FlowVLA: offline loading, noise -> chunk determinism, TensorDict API, and that it learns."""

import math
import socket

import pytest
import torch
from tensordict import NonTensorStack, TensorDict

from sarl_torchrl.envs.tasks import objects as O
from sarl_torchrl.vla.base import CHUNK_KEY, NOISE_KEY
from sarl_torchrl.vla.flow import DEFAULT_CHECKPOINT, FlowNet, FlowVLA, PromptEncoder, featurize, save_flow_net


@pytest.fixture(scope="module")
def vla():
    return FlowVLA.load()


def obs(b=2, n=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    state = torch.tensor([0.0, 0.0, 0.17, 0, 1, 0, 0, 0.08]).repeat(b, 1)
    objects = torch.zeros(b, n, 12)
    objects[..., :2] = torch.rand(b, n, 2, generator=g) * 0.3 - 0.15
    objects[..., 2] = 0.02
    objects[..., 3] = 1
    objects[..., 7:10] = 0.02
    objects[..., 10] = torch.arange(n) % 9
    return state, objects


def test_shipped_checkpoint_loads_with_no_network(monkeypatch):
    def refuse(*args, **kwargs):
        raise OSError("network disabled in this test")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket, "create_connection", refuse)
    PromptEncoder._shared = None  # force a fresh load of the sentence encoder too
    assert DEFAULT_CHECKPOINT.exists()
    vla = FlowVLA.load()
    state, objects = obs(1)
    chunk = vla.act(state, objects, ["pick up the red cube"])
    assert chunk.shape == (1, 10, 7) and torch.isfinite(chunk).all()
    assert "command" in vla.checkpoint_meta and "seed" in vla.checkpoint_meta


def test_same_noise_same_chunk_and_noise_matters(vla):
    state, objects = obs(2)
    prompts = ["pick up the red cube", "move left"]
    noise = torch.randn(2, *vla.noise_shape, generator=torch.Generator().manual_seed(0))
    a = vla.act(state, objects, prompts, noise=noise)
    b = vla.act(state, objects, prompts, noise=noise.clone())
    assert torch.equal(a, b)
    c = vla.act(state, objects, prompts, noise=noise + 1.0)
    assert not torch.allclose(a, c)
    assert a.shape == (2, 10, 7) and a.abs().max() <= 1.0


def test_noise_temperature_scales_only_the_noise_the_vla_draws_itself():
    state, objects = obs(2)
    prompts = ["pick up the red cube", "move left"]
    cold = FlowVLA.load(noise_temperature=0.0)
    zero = torch.zeros(2, *cold.noise_shape)
    assert torch.equal(cold.act(state, objects, prompts), cold.act(state, objects, prompts, noise=zero))
    assert torch.equal(cold.act(state, objects, prompts), cold.act(state, objects, prompts))  # deterministic
    # noise given from outside (DSRL's) is used as given, whatever the temperature
    given = torch.randn(2, *cold.noise_shape, generator=torch.Generator().manual_seed(3))
    warm = FlowVLA.load(noise_temperature=1.0)
    assert torch.equal(cold.act(state, objects, prompts, noise=given), warm.act(state, objects, prompts, noise=given))
    # temperature t draws t * N(0, 1) from the same seeded generator
    half, unit = FlowVLA.load(noise_temperature=0.5, seed=7), FlowVLA.load(seed=7)
    ref = torch.randn(2, *unit.noise_shape, generator=torch.Generator().manual_seed(7))
    assert torch.allclose(half.act(state, objects, prompts), unit.act(state, objects, prompts, noise=0.5 * ref))
    with pytest.raises(ValueError, match="noise_temperature"):
        FlowVLA.load(noise_temperature=-0.1)


def test_prompt_changes_the_chunk(vla):
    from sarl_torchrl.envs.maniskill import ManiSkillEnv

    env = ManiSkillEnv("SARL-Pretrain-A-v1")
    env.set_seed(2**30 + 7)  # a held-out pretraining seed
    td = env.reset()
    env.close()
    state, objects = td["observation", "state"][None], td["observation", "objects"][None]
    b = 16  # average over initial noises: the policy is a distribution

    def rep(x):
        return x.repeat(b, *([1] * (x.ndim - 1)))

    left = vla.act(rep(state), rep(objects), ["go left"] * b)[:, :5, 1].mean()
    right = vla.act(rep(state), rep(objects), ["go right"] * b)[:, :5, 1].mean()
    up = vla.act(rep(state), rep(objects), ["lift up"] * b)[:, :5, 2].mean()
    # left = -y, right = +y in the camera's terms; up = +z
    assert left < 0 < right and right - left > 0.1
    assert up > 0.1


def test_tensordict_api_uses_torchrl_vla_keys(vla):
    state, objects = obs(2)
    td = TensorDict(
        {
            "observation": {"state": state, "objects": objects},
            "language_instruction": NonTensorStack("move left", "move right"),
            NOISE_KEY: torch.zeros(2, *vla.noise_shape),
        },
        batch_size=[2],
    )
    out = vla(td)
    assert out[CHUNK_KEY].shape == (2, 10, 7)
    assert torch.equal(out[CHUNK_KEY], vla.act(state, objects, ["move left", "move right"], noise=torch.zeros(2, 10, 7)))
    assert ("observation", "objects") in vla.in_keys and "language_instruction" in vla.in_keys


def test_flow_matching_learns_a_tiny_problem(tmp_path):
    """Two prompts -> two constant chunks: 300 steps of rectified flow recover both."""
    torch.manual_seed(0)
    net = FlowNet(chunk_size=4, d_model=32, layers=1, heads=2, head_hidden=128)
    enc = PromptEncoder()
    emb = enc(["move left", "move right"])
    state, objects = obs(64, seed=1)
    proprio, feats = featurize(state, objects)
    mask = torch.ones(feats.shape[:2], dtype=torch.bool)
    which = torch.arange(64) % 2
    target = torch.zeros(64, 4, 7)
    target[..., 1] = torch.where(which == 0, -0.6, 0.6)[:, None]
    opt = torch.optim.Adam(net.parameters(), 3e-3)
    for _ in range(300):
        ctx = net.context(emb[which], proprio, feats, mask)
        x0 = torch.randn_like(target)
        t = torch.rand(64)
        xt = (1 - t)[:, None, None] * x0 + t[:, None, None] * target
        loss = ((net.velocity(ctx, xt, t) - (target - x0)) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    path = tmp_path / "tiny.safetensors"
    save_flow_net(net.eval(), path, seed=0)
    vla = FlowVLA.load(path, integration_steps=10)
    chunk = vla.act(state[:2], objects[:2], ["move left", "move right"])
    assert chunk[0, :, 1].mean() == pytest.approx(-0.6, abs=0.15)
    assert chunk[1, :, 1].mean() == pytest.approx(0.6, abs=0.15)


def test_missing_checkpoint_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="pretrain-vla"):
        FlowVLA.load(tmp_path / "nope.safetensors")


def test_rel_scale_scales_only_the_tcp_offsets_and_travels_in_the_checkpoint(tmp_path):
    state, objects = obs(3, seed=2)
    p1, f1 = featurize(state, objects)
    p20, f20 = featurize(state, objects, rel_scale=20.0)
    assert torch.equal(p1, p20)
    assert torch.allclose(f20[..., 3:6], 20 * f1[..., 3:6], atol=1e-6)
    assert torch.equal(f20[..., :3], f1[..., :3]) and torch.equal(f20[..., 6:], f1[..., 6:])
    net = FlowNet(chunk_size=4, d_model=32, layers=1, heads=2, head_hidden=64, rel_scale=20.0)
    save_flow_net(net.eval(), tmp_path / "r.safetensors", seed=0)
    loaded = FlowVLA.load(tmp_path / "r.safetensors")
    assert loaded.net.rel_scale == 20.0
    # a checkpoint saved before rel_scale existed (no key in its config) reads offsets in metres
    old = FlowNet(chunk_size=4, d_model=32, layers=1, heads=2, head_hidden=64)
    old.config.pop("rel_scale")
    save_flow_net(old.eval(), tmp_path / "old.safetensors", seed=0)
    assert FlowVLA.load(tmp_path / "old.safetensors").net.rel_scale == 1.0


def test_symmetric_yaw_features_see_a_cube_turned_by_a_quarter_as_the_same_cube():
    """v5's features: a camera cannot tell a cube's four identical poses apart, nor may the VLA."""
    state = torch.zeros(1, 8)
    state[:, 3] = 1.0

    def cube(yaw, shape="cube"):
        o = torch.zeros(1, 1, 12)
        o[..., 3], o[..., 6] = math.cos(yaw / 2), math.sin(yaw / 2)
        o[..., 7:10] = 0.02
        o[..., 11] = O.SHAPES.index(shape)
        return o

    sym = [featurize(state, cube(y), 20.0, "symmetric")[1] for y in (0.3, 0.3 + math.pi / 2)]
    raw = [featurize(state, cube(y), 20.0, "raw")[1] for y in (0.3, 0.3 + math.pi / 2)]
    assert torch.allclose(*sym, atol=1e-6) and not torch.allclose(*raw, atol=1e-3)
    bar = [featurize(state, cube(y, "bar"), 20.0, "symmetric")[1] for y in (0.3, 0.3 + math.pi / 2)]
    assert not torch.allclose(*bar, atol=1e-3)  # a bar turned by a quarter is another pose
    with pytest.raises(ValueError, match="yaw_features"):
        featurize(state, cube(0.0), 20.0, "none")


def test_perception_noise_moves_rows_by_its_stds_and_keeps_quaternions_unit():
    from sarl_torchrl.vla.pretrain import PerceptionNoise

    rows = torch.zeros(4000, 3, 12)
    rows[..., 3], rows[..., 7:10] = 1.0, 0.02
    noisy = PerceptionNoise(pos_std=0.002, yaw_std_deg=3.0, size_std=0.001)(rows, torch.Generator().manual_seed(0))
    assert abs(float((noisy[..., :3] - rows[..., :3]).std()) - 0.002) < 1e-4
    yaw = 2 * torch.atan2(noisy[..., 6], noisy[..., 3])
    assert abs(float(yaw.std()) - math.radians(3.0)) < 2e-3
    assert torch.allclose(noisy[..., 3:7].norm(dim=-1), torch.ones(4000, 3), atol=1e-6)
    assert not PerceptionNoise().active
    with pytest.raises(ValueError):
        PerceptionNoise(outlier_prob=2.0)
