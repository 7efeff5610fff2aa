"""The openpi wire codec and the observation / action adapters, against hand computations."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest
import torch

from sarl_torchrl.vla import wire
from sarl_torchrl.vla.adapters import ActionAdapter, ObservationMap, from_preset, resize_with_pad


def test_wire_round_trip_keeps_dtype_shape_and_values():
    msg = {
        "observation/state": np.arange(8, dtype=np.float32),
        "img": np.arange(24, dtype=np.uint8).reshape(2, 4, 3),
        "ids": np.array([1, 2], dtype=np.int64),
        "flag": np.bool_(True),
        "prompt": "pick up the cube",
        "n": 3,
        "nested": {"a": [np.zeros((2, 2), dtype=np.float64)]},
    }
    out = wire.unpackb(wire.packb(msg))
    for key in ("observation/state", "img", "ids"):
        assert out[key].dtype == msg[key].dtype and out[key].shape == msg[key].shape
        np.testing.assert_array_equal(out[key], msg[key])
    assert out["prompt"] == "pick up the cube" and out["n"] == 3 and bool(out["flag"]) is True
    assert out["nested"]["a"][0].shape == (2, 2)
    out["img"][0, 0, 0] = 9  # writable, not a view on the frame


def test_wire_is_openpis_layout_and_refuses_object_arrays():
    raw = msgpack.unpackb(wire.packb({"a": np.ones(3, dtype="<f4")}), raw=False)
    assert raw["a"][b"__ndarray__"] is True and raw["a"][b"dtype"] == "<f4" and list(raw["a"][b"shape"]) == [3]
    with pytest.raises(wire.WireError):
        wire.packb({"a": np.array([object()], dtype=object)})
    forged = msgpack.packb({"a": {b"__ndarray__": True, b"data": b"\0" * 8, b"dtype": "|O", b"shape": [1]}}, use_bin_type=True)
    with pytest.raises(wire.WireError):
        wire.unpackb(forged)
    short = msgpack.packb({"a": {b"__ndarray__": True, b"data": b"\0" * 4, b"dtype": "<f4", b"shape": [2]}}, use_bin_type=True)
    with pytest.raises(wire.WireError, match="4 bytes"):
        wire.unpackb(short)
    with pytest.raises(wire.WireError):
        wire.unpackb(b"\xc1not msgpack")


def test_resize_with_pad_keeps_aspect_and_pads_black():
    img = torch.full((1, 3, 2, 4), 200, dtype=torch.uint8)  # wide: fits 4x4 as a 2-row band in the middle
    out = resize_with_pad(img, 4, 4)
    assert out.shape == (1, 3, 4, 4) and out.dtype == torch.uint8
    assert (out[:, :, 1:3] == 200).all() and (out[:, :, 0] == 0).all() and (out[:, :, 3] == 0).all()
    assert resize_with_pad(img, 2, 4) is img


def test_libero_state_layout_by_hand():
    obs, _ = from_preset("libero")
    half = math.sqrt(0.5)
    proprio = torch.tensor([0.1, -0.2, 0.3, half, 0.0, 0.0, half, 0.06])  # wxyz: 90 degrees about z, fingers 6 cm apart
    state = obs.state_vector(obs.state["observation/state"], proprio)
    np.testing.assert_allclose(state, [0.1, -0.2, 0.3, 0, 0, math.pi / 2, 0.03, -0.03], atol=1e-6)
    images = {"global": torch.zeros(3, 64, 64, dtype=torch.uint8), "hand": torch.zeros(3, 128, 128, dtype=torch.uint8)}
    msg = obs.request(proprio, None, "put the bowl on the plate", images)
    assert msg["observation/image"].shape == (224, 224, 3) and msg["observation/wrist_image"].shape == (224, 224, 3)
    assert msg["prompt"] == "put the bowl on the plate" and "observation/objects" not in msg
    with pytest.raises(KeyError, match="hand"):
        obs.request(proprio, None, "x", {"global": images["global"]})


def test_droid_state_reads_joints_and_gripper_closure():
    obs, act = from_preset("droid")
    assert obs.reads_joints and obs.cameras == ("global", "hand")
    qpos = torch.arange(9, dtype=torch.float32) / 10
    proprio = torch.tensor([0, 0, 0, 1, 0, 0, 0, 0.02])
    msg = obs.request(proprio, None, "x", {c: torch.zeros(3, 8, 8, dtype=torch.uint8) for c in obs.cameras}, qpos)
    np.testing.assert_allclose(msg["observation/joint_position"], qpos[:7].numpy())
    np.testing.assert_allclose(msg["observation/gripper_position"], [0.75])  # 2 cm of 8 cm open
    out = act(np.array([[0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 1.0], [0] * 7 + [0.0]]))
    np.testing.assert_allclose(out[0].numpy(), [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, -1.0], atol=1e-6)
    assert out[1, -1] == 1.0  # DROID 0 = open -> ours +1


def test_libero_actions_by_hand():
    _, act = from_preset("libero", action={"chunk": 2})
    # 1 unit = 5 cm (ours: 1 = 10 cm); 0.2 units of axis-angle about z = 0.1 rad (ours: 1 = 0.1 rad); +1 = close (ours -1).
    a = np.array([[1.0, -0.5, 0.0, 0.0, 0.0, 0.2, 1.0], [0, 0, 0, 0, 0, 0, -1.0], [9, 9, 9, 9, 9, 9, 9]], dtype=np.float32)
    out = act(a)
    assert out.shape == (2, 7)  # chunk slicing
    np.testing.assert_allclose(out[0].numpy(), [0.5, -0.25, 0.0, 0.0, 0.0, 1.0, -1.0], atol=1e-5)
    assert out[1, 6] == 1.0


def test_identity_adapter_and_bad_configs():
    a = np.random.default_rng(0).uniform(-1, 1, (4, 7)).astype(np.float32)
    np.testing.assert_array_equal(ActionAdapter()(a).numpy(), a)
    with pytest.raises(ValueError, match="6"):
        ActionAdapter(pos_unit=0.05)(np.zeros((3, 5)))
    with pytest.raises(ValueError, match="gripper"):
        ActionAdapter(gripper="sideways")
    with pytest.raises(ValueError, match="unknown state"):
        ObservationMap(state={"s": ["elbow_angle"]})
    with pytest.raises(ValueError, match="unknown preset"):
        from_preset("aloha")
    with pytest.raises(ValueError, match="unknown observation/action"):
        from_preset("libero", observation={"camera": "x"})


def test_a_lerobot_request_becomes_a_lerobot_batch():
    """The request the lerobot preset sends, after the wire, is LeRobot's batch of one (CHW float in [0, 1])."""
    from sarl_torchrl.vla.lerobot_policy import to_batch

    obs, _ = from_preset("lerobot")
    img = torch.randint(0, 256, (3, 64, 64), dtype=torch.uint8)
    proprio = torch.tensor([0.1, 0.0, 0.2, 1.0, 0.0, 0.0, 0.0, 0.08])
    req = wire.unpackb(wire.packb(obs.request(proprio, None, "put the cube in the bin", {"global": img, "hand": img})))
    batch = to_batch(req)
    for key in ("observation.images.image", "observation.images.wrist_image"):
        assert batch[key].shape == (1, 3, 256, 256) and batch[key].dtype == torch.float32
        assert 0.0 <= float(batch[key].min()) and float(batch[key].max()) <= 1.0
    np.testing.assert_allclose(batch["observation.state"][0].numpy(), [0.1, 0, 0.2, 0, 0, 0, 0.04, -0.04], atol=1e-6)
    assert batch["task"] == ["put the cube in the bin"]
    with pytest.raises(ValueError, match="task"):
        to_batch({k: v for k, v in req.items() if k != "task"})
    with pytest.raises(ValueError, match="HWC uint8"):
        to_batch({**req, "observation.images.image": np.zeros((3, 8, 8), dtype=np.uint8)})


def test_a_rotation_about_several_axes_converts_and_clips_by_norm():
    from mani_skill.utils.geometry.rotation_conversions import axis_angle_to_matrix, euler_angles_to_matrix

    _, act = from_preset("libero")
    aa = torch.tensor([0.02, -0.03, 0.04])  # policy units (x 0.5 rad): a small rotation about a skew axis
    out = act(np.array([[0, 0, 0, *aa.tolist(), 0.0]], dtype=np.float32))[0]
    # Our XYZ-Euler delta (x 0.1 rad) must be the same rotation as the policy's axis-angle.
    np.testing.assert_allclose(
        euler_angles_to_matrix(out[3:6] * 0.1, "XYZ").numpy(), axis_angle_to_matrix(aa * 0.5).numpy(), atol=1e-6
    )
    big = act(np.array([[0, 0, 0, 1.0, 0.5, 0.0, 0.0]], dtype=np.float32))[0, 3:6]  # 0.56 rad: past our unit
    assert big.norm().item() == pytest.approx(1.0, abs=1e-6)  # clipped by norm, direction kept
    from mani_skill.utils.geometry.rotation_conversions import matrix_to_euler_angles

    euler = matrix_to_euler_angles(axis_angle_to_matrix(torch.tensor([0.5, 0.25, 0.0])), "XYZ")
    np.testing.assert_allclose(big.numpy(), (euler / euler.norm()).numpy(), atol=1e-5)  # not clamped per component


def test_a_project_vla_with_other_action_sizes_passes_through():
    a = np.arange(12, dtype=np.float32).reshape(3, 4)
    np.testing.assert_array_equal(ActionAdapter()(a).numpy(), a)
    np.testing.assert_array_equal(ActionAdapter(chunk=2)(a).numpy(), a[:2])
