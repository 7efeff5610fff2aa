"""VLATransform (the VLA as a transform) and the reset-to-home controller, in the real sim."""

import pytest
import torch
from torchrl.envs import Compose, RewardSum, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs

from sarl_torchrl.envs.maniskill import ManiSkillEnv
from sarl_torchrl.transforms import ResetHomeController, VLATransform, is_reset_home
from sarl_torchrl.vla import SkillVLA
from sarl_torchrl.vla.base import VLA

TASK = "SARL-PlaceCubeOnPlate-v2"


class RecordingVLA(VLA):
    """Moves +x at a fixed speed and records the TCP position it was queried with."""

    def __init__(self, chunk_size=10):
        super().__init__(chunk_size=chunk_size)
        self.queried, self.resets, self.noises = [], 0, []

    def act(self, state, objects, prompts, noise=None, image=None):
        self.queried.append((state[:, :3].clone(), list(prompts)))
        self.noises.append(noise)
        a = torch.zeros(state.shape[0], self.chunk_size, 7)
        a[..., 0] = 0.15
        a[..., 6] = 1.0
        return a

    def reset(self, mask=None):
        self.resets += 1


@pytest.fixture
def base():
    env = ManiSkillEnv(TASK, image="on_demand")
    yield env
    env.close()


def make(base, vla, **kw):
    """The prompt-reading VLATransform: each step's prompt is the text at "vla_prompt"."""
    return TransformedEnv(base, Compose(VLATransform(vla, **kw), StepCounter(), RewardSum()))


def send(td, prompt):
    td.set_non_tensor("vla_prompt", prompt)
    return td


def test_specs_and_stock_transforms(base):
    env = make(base, SkillVLA(), high_level_step=5, render_image=True)
    check_env_specs(env)
    assert list(env.full_action_spec.keys()) == ["vla_prompt"]  # the outer action is the prompt text
    td = env.rollout(3)  # rand_action sends the spec's example prompt
    assert td["next", "observation", "image"].shape == (3, 3, 64, 64)
    assert td["next", "step_count"].flatten().tolist() == [1, 2, 3]  # StepCounter counts decisions
    assert td["next", "base_steps"].flatten().tolist() == [5, 5, 5]


def test_chunks_are_requeried_with_fresh_observations(base):
    vla = RecordingVLA(chunk_size=10)
    env = make(base, vla, high_level_step=20, policy_chunk_size=5)
    td = env.reset()
    nxt = env.step(send(td, "move forward"))["next"]
    assert int(nxt["base_steps"]) == 20
    assert len(vla.queried) == 4  # every 5 base steps
    xs = [float(s[0, 0]) for s, _ in vla.queried]
    assert all(b > a + 0.005 for a, b in zip(xs, xs[1:])), xs  # each query saw the arm further along
    assert xs[0] == pytest.approx(float(td["observation", "state"][0]))
    assert all(p == ["move forward"] for _, p in vla.queried)
    assert float(nxt["observation", "state"][0]) > xs[-1]


def test_early_stop_on_done_and_reward_sum(base):
    vla = RecordingVLA(chunk_size=10)
    env = make(base, vla, high_level_step=500)  # longer than the 120-step horizon
    td = env.reset()
    nxt = env.step(send(td, "anything"))["next"]
    assert int(nxt["base_steps"]) == base.max_episode_steps
    assert bool(nxt["truncated"]) and bool(nxt["done"])
    assert int(base.unwrapped.elapsed_steps[0]) == base.max_episode_steps  # no step after done


def test_success_stops_the_decision_and_reward_is_summed():
    base = ManiSkillEnv(TASK, reward_mode="dense")
    try:
        env = make(base, SkillVLA(), high_level_step=60)
        env.set_seed(3)
        td = env.reset()
        first = env.step(send(td, "pick up the red cube"))["next"]
        # dense reward = number of stages done at each step, summed over the decision's base steps
        assert float(first["reward"]) >= 1.0 and int(first["base_steps"]) == 60
        second = env.step(send(first, "place it on the green plate"))["next"]
        assert bool(second["success"]) and bool(second["done"]) and int(second["base_steps"]) < 60
        assert float(second["episode_reward"]) == pytest.approx(float(first["reward"]) + float(second["reward"]))
    finally:
        base.close()


def test_the_prompt_is_read_from_the_tensordict_and_a_missing_one_is_an_error(base):
    vla = RecordingVLA()
    env = make(base, vla, high_level_step=3)
    td = env.reset()
    nxt = env.step(send(td, "move up"))["next"]
    assert nxt["prompt"] == "move up" and vla.queried[-1][1] == ["move up"]
    with pytest.raises(KeyError, match="vla_prompt"):
        env.step(nxt.exclude("vla_prompt"))
    with pytest.raises(ValueError, match="empty prompt"):
        env.step(send(nxt, " "))
    fixed = TransformedEnv(base, VLATransform(vla, "move left", high_level_step=3))
    td = fixed.reset()
    assert fixed.action_spec.n == 1  # "the prompt": DSRL / Residual put their own action on top
    td["action"] = torch.tensor(0)
    assert fixed.step(send(td, "ignored"))["next", "prompt"] == "move left" and vla.queried[-1][1] == ["move left"]


def test_reset_home_is_routed_to_the_controller_and_gets_home(base):
    vla = RecordingVLA()
    env = make(base, vla, high_level_step=30)
    env.set_seed(1)
    td = env.reset()
    start = td["observation", "state"].clone()
    away = env.step(send(td, "move forward"))["next"]
    assert (away["observation", "state"][:3] - start[:3]).norm() > 0.05
    n_vla = len(vla.queried)
    home = env.step(send(away, "reset to home"))["next"]
    home = env.step(send(home, "reset to home"))["next"]
    assert len(vla.queried) == n_vla  # the VLA was never asked
    assert (home["observation", "state"][:3] - start[:3]).norm() < 0.015
    assert home["observation", "state"][7] > 0.07  # gripper open, as at the start


def test_reset_home_phrasings():
    assert all(map(is_reset_home, ["reset to home", "Reset to home.", "go home", "return to home", "reset the arm to home"]))
    assert not any(map(is_reset_home, ["pick up the red cube", "move left", "home run"]))
    with pytest.raises(RuntimeError):
        ResetHomeController().act(torch.zeros(1, 8), torch.zeros(1, 1, 12), ["reset to home"])


def test_bad_arguments():
    with pytest.raises(ValueError):
        VLATransform(SkillVLA(), "", high_level_step=5)
    with pytest.raises(ValueError):
        VLATransform(SkillVLA(), "a", high_level_step=0)


def test_initial_noise_in_the_input_reaches_every_query_of_the_decision(base):
    vla = RecordingVLA(chunk_size=10)
    env = make(base, vla, high_level_step=10, policy_chunk_size=5)
    td = env.reset()
    td["vla_noise"] = torch.full((10, 7), 0.25)
    env.step(send(td, "move forward"))
    assert len(vla.noises) == 2 and all(torch.equal(n, torch.full((1, 10, 7), 0.25)) for n in vla.noises)
    vla.noises.clear()
    td = env.reset()
    env.step(send(td, "move forward"))
    assert vla.noises == [None, None]  # no noise given: the VLA samples its own


class PixelRecordingVLA(VLA):
    """Reads the scene and wrist cameras (no object rows), moves down, records what it was given."""

    needs_objects = False

    def __init__(self):
        super().__init__(chunk_size=2, cameras=("global", "hand"))
        self.seen = []

    def act(self, state, objects, prompts, noise=None, images=None, **inputs):
        self.seen.append((objects, {c: f.clone() for c, f in images.items()}, state[:, 2].clone()))
        a = torch.zeros(state.shape[0], self.chunk_size, 7)
        a[..., 2] = -0.3
        a[..., 6] = 1.0
        return a


def test_a_pixel_vla_gets_its_cameras_rendered_at_every_query():
    vla = PixelRecordingVLA()
    env = ManiSkillEnv(TASK, camera_sizes={"hand": 48})
    try:
        assert "hand" in env.cameras
        t = make(env, vla, high_level_step=6, policy_chunk_size=2)
        td = t.reset()
        cam = env.unwrapped._sensors["hand"].camera
        z0 = float(cam.global_pose.p.reshape(-1)[2])
        t.step(send(td, "move down"))
        assert len(vla.seen) == 3  # 6 base steps, a query every 2: each query rendered its own frames
        for objects, images, _ in vla.seen:
            assert objects is None  # no object rows for a VLA that does not read them
            assert images["global"].shape == (1, 3, 64, 64) and images["hand"].shape == (1, 3, 48, 48)
            assert images["global"].dtype == torch.uint8
        assert vla.seen[2][2] < vla.seen[0][2] - 0.01
        z1 = float(cam.global_pose.p.reshape(-1)[2])
        assert z1 < z0 - 0.01  # the wrist camera is mounted on the hand: it went down with it
        assert (vla.seen[0][1]["hand"].float() - vla.seen[0][1]["global"].float()[..., :48, :48]).abs().mean() > 5
    finally:
        env.close()
    plain = ManiSkillEnv(TASK)
    try:
        assert "hand" not in plain.cameras  # the wrist camera is built only when a VLA asks for it
    finally:
        plain.close()
    with pytest.raises(ValueError, match="no camera"):
        ManiSkillEnv(TASK, camera_sizes={"wrist": 64})


def test_the_q_functions_image_is_the_frame_area_downsampled_and_the_vlm_keeps_the_whole_frame():
    from sarl_torchrl.transforms.vla import VLM_IMAGE_KEY, downsample

    frame = torch.arange(2 * 3 * 8 * 8, dtype=torch.float32).reshape(2, 3, 8, 8).to(torch.uint8)
    small = downsample(frame, 2)
    assert small.shape == (2, 3, 2, 2) and small.dtype == torch.uint8
    assert small[1, 2, 0, 1].item() == round(frame[1, 2, :4, 4:].float().mean().item())  # one 4x4 block's mean
    assert downsample(frame, 8) is frame and downsample(frame, None) is frame
    with pytest.raises(ValueError, match="downsample"):
        downsample(frame, 16)
    env = ManiSkillEnv(TASK, image="on_demand", image_size=128)
    try:
        t = make(env, SkillVLA(), high_level_step=3, render_image=True, image_size=64, vlm_image_key=VLM_IMAGE_KEY)
        check_env_specs(t)
        td = t.reset()
        q_img, vlm_img = td["observation", "image"], td[VLM_IMAGE_KEY]
        assert q_img.shape == (3, 64, 64) and vlm_img.shape == (3, 128, 128)
        assert torch.equal(q_img, downsample(vlm_img, 64))  # one render: the Q-function's is the VLM's, binned 2x2
    finally:
        env.close()
