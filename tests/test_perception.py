"""Perception (sarl_torchrl/perception): object rows from the scene camera's RGB-D, tracked between frames.

The simulator's rows are read here only to grade what perception made from pixels.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torchrl.envs import TransformedEnv

from sarl_torchrl.envs.maniskill import PERCEIVED_KEY, ManiSkillEnv
from sarl_torchrl.envs.tasks import objects as O
from sarl_torchrl.perception import Camera, perceive_rgbd
from sarl_torchrl.perception.detect import Detection
from sarl_torchrl.perception.tracker import ObjectTracker
from sarl_torchrl.transforms.perception import PerceptionTransform


@pytest.fixture(scope="module")
def stack_env():
    env = ManiSkillEnv("SARL-StackTower-v2", image="on_demand", image_size=256)
    yield env
    env.close()


def test_the_camera_model_maps_a_pixel_and_its_depth_back_to_the_point():
    cam = Camera((256, 256))
    p = np.array([[0.05, -0.1, 0.02], [-0.2, 0.15, 0.0]])
    uv = cam.to_image(p)
    depth = (cam.R @ (p - cam.eye).T)[2]  # along the optical axis, what an RGB-D camera reports
    assert np.allclose(cam.to_world(uv, depth), p, atol=1e-6)  # a micron (the pose is stored in float32)
    assert np.allclose(cam.to_table(uv[1:], 0.0), p[1:, :2], atol=1e-6)


def test_rgbd_perception_places_every_cube_of_a_reset_to_millimetres(stack_env):
    stack_env.set_seed(1000)
    td = stack_env.reset()
    rgb, depth = stack_env.render_cameras(("global",), depth=True)["global"]
    dets, held = perceive_rgbd(rgb, depth, td["observation", "state"])
    tracker = ObjectTracker(stack_env.unwrapped.OBJECTS)
    tracker.update(dets, held, td["observation", "state"])
    truth = td["observation", "objects"]
    assert held is None and tracker.seen.all()
    err = np.linalg.norm(tracker.rows[:, :3] - truth[:, :3].numpy(), axis=1)
    assert err.max() < 0.005  # 5 mm (docs/results/perception: median 1 mm)
    assert np.allclose(tracker.rows[:, O.COLOUR], truth[:, O.COLOUR]) and np.allclose(tracker.rows[:, O.SHAPE], truth[:, O.SHAPE])


def _det(colour, shape, xy, half=0.02, pixels=200, z=0.02, yaw=0.0):
    return Detection(colour, shape, pixels, (0.0, 0.0), xy, (half, half, half), np.zeros((1, 1), bool), z=z, yaw=yaw)


def _state(tcp, width):
    return torch.tensor([*tcp, 1.0, 0.0, 0.0, 0.0, width])


def test_the_tracker_holds_only_what_still_fingers_close_on_and_drops_it_on_its_support():
    t = ObjectTracker((O.cube("red"), O.cube("blue")))
    t.update([_det("red", "cube", (0.1, 0.0)), _det("blue", "cube", (-0.1, 0.0))], None, _state((0.1, 0.0, 0.2), 0.08))
    assert t.seen.all() and t.held is None
    for w in (0.07, 0.05, 0.041):  # closing: every width passes the "closed on something" band
        t.track(_state((0.1, 0.0, 0.02), w))
        assert t.held is None
    t.track(_state((0.1, 0.0, 0.02), 0.041))  # still: blocked by the red cube
    assert t.held == 0
    t.track(_state((-0.1, 0.0, 0.12), 0.041))  # carried over the blue cube
    assert np.allclose(t.rows[0, :3], [-0.1, 0.0, 0.12], atol=1e-9)
    t.update([_det("red", "cube", (0.3, 0.3), pixels=40)], None, _state((-0.1, 0.0, 0.12), 0.041))
    assert np.allclose(t.rows[0, :2], [-0.1, 0.0])  # a frame does not move what the hand holds
    t.track(_state((-0.1, 0.0, 0.12), 0.06))  # opened: it falls onto the blue cube's top
    assert t.held is None and np.isclose(t.rows[0, 2], 0.04 + 0.02)


def test_the_tracker_ignores_a_partial_view_and_keeps_alike_objects_apart():
    t = ObjectTracker((O.plate("white", name="left_plate"), O.plate("white", name="right_plate")))
    t.update(
        [_det("white", "plate", (0.0, 0.15), half=0.06, z=0.004), _det("white", "plate", (0.0, -0.15), half=0.06, z=0.004)],
        None,
        _state((0.0, 0.0, 0.3), 0.08),
    )
    assert t.rows[0, 1] < 0 < t.rows[1, 1]  # left is -y
    t.update([_det("white", "plate", (0.02, -0.12), half=0.03, z=0.004)], None, _state((0.0, 0.0, 0.3), 0.08))
    assert np.isclose(t.rows[0, 1], -0.15)  # half the plate's size: a part of it behind the arm
    t.update([_det("white", "plate", (0.01, 0.16), half=0.06, z=0.004)], None, _state((0.0, 0.0, 0.3), 0.08))
    assert np.isclose(t.rows[1, 1], 0.16) and np.isclose(t.rows[0, 1], -0.15)


def test_perception_transform_frames_a_reset_and_each_decision_only(stack_env):
    perceive = PerceptionTransform(stack_env.unwrapped.OBJECTS, every=4, retry=2)
    env = TransformedEnv(stack_env, perceive)
    assert env.observation_spec[PERCEIVED_KEY].shape == (3, 12)
    stack_env.set_seed(1001)
    td = env.reset()
    assert perceive.frames == 1 and td[PERCEIVED_KEY].shape == (3, 12)
    for _ in range(8):
        td = env.step(td.set("action", torch.zeros(7)))["next"]
    assert perceive.frames == 3  # steps 4 and 8 (every object seen at the reset: no retry)
    assert (td[PERCEIVED_KEY][:, :3] - td["observation", "objects"][:, :3]).norm(dim=-1).max() < 0.01
    with pytest.raises(ValueError, match=">= 1"):
        PerceptionTransform(stack_env.unwrapped.OBJECTS, every=0)
