"""Scripted skills: geometry helpers and closed-loop behaviour in the real sim."""

import math

import pytest
import torch

from sarl_torchrl.envs import skills as S
from sarl_torchrl.envs.maniskill import ManiSkillEnv
from sarl_torchrl.envs.tasks import objects as O


def test_down_quat_and_yaw_round_trip():
    yaw = torch.tensor([0.0, 0.5, -1.2, 3.0])
    assert torch.allclose(S.tcp_yaw(S.down_quat(yaw)), yaw, atol=1e-5)
    assert torch.allclose(S.down_quat(torch.tensor([0.0])), torch.tensor([[0.0, 1.0, 0.0, 0.0]]))


def _obj(shape, yaw):
    row = torch.zeros(1, 12)
    row[0, 3] = math.cos(yaw / 2)
    row[0, 6] = math.sin(yaw / 2)
    row[0, O.SHAPE] = O.SHAPES.index(shape)
    return row


def test_grasp_yaw_uses_object_symmetry():
    # Cubes: any multiple of 90 degrees, nearest the home yaw.
    assert S.grasp_yaw(_obj("cube", 1.0)).item() == pytest.approx(1.0 - math.pi / 2, abs=1e-5)
    # Bars: the fingers must close across the short side (period 180 degrees).
    assert S.grasp_yaw(_obj("bar", 1.0)).item() == pytest.approx(1.0, abs=1e-5)
    assert S.grasp_yaw(_obj("bar", 2.5)).item() == pytest.approx(2.5 - math.pi, abs=1e-5)
    assert S.grasp_yaw(_obj("ball", 1.0)).item() == pytest.approx(0.0)


def test_pose_action_is_bounded_and_points_at_the_target():
    state = torch.tensor([[0.0, 0.0, 0.2, 0.0, 1.0, 0.0, 0.0, 0.08]])
    a = S.pose_action(state, torch.tensor([[1.0, 0.0, 0.2]]), torch.zeros(1), torch.ones(1))
    assert a.shape == (1, 7) and a[0, 0] > 0.99 and a[0, 1:6].abs().max() < 1e-5 and a[0, 6] == 1
    assert a.abs().max() <= 1.0


def test_unknown_directions_are_rejected():
    with pytest.raises(ValueError):
        S.Move("sideways")
    with pytest.raises(ValueError):
        S.Push(0, "up")


def run(env, td, skill, max_steps=250):
    state, objects = td["observation", "state"][None], td["observation", "objects"][None]
    skill.start(state, objects)
    for _ in range(max_steps):
        action, done = skill.step(state, objects)
        if done.all():
            break
        td.set("action", action[0])
        td = env.step(td)["next"]
        state, objects = td["observation", "state"][None], td["observation", "objects"][None]
    assert skill.done.all(), f"{type(skill).__name__} did not finish"
    return td


@pytest.fixture()
def env():
    e = ManiSkillEnv("SARL-PlaceCubeOnPlate-v2", max_episode_steps=1000)
    e.set_seed(3)
    yield e
    e.close()


def test_pick_lifts_the_cube_and_place_sets_it_on_the_plate(env):
    td = env.reset()
    red = env.object_names.index("red_cube")
    plate = env.object_names.index("green_plate")
    pick = S.Pick(red)
    td = run(env, td, pick)
    assert pick.succeeded.all()
    assert td["observation", "objects"][red, 2] > 0.1
    assert td["stages", "red_cube_grasped"].item()
    td = run(env, td, S.PlaceOn(plate, held=red))
    for _ in range(5):
        td.set("action", torch.tensor([0, 0, 0, 0, 0, 0, 1.0]))
        td = env.step(td)["next"]
    assert td["stages", "red_cube_on_green_plate"].item()
    assert td["success"].item()


def test_move_gripper_lift_reset_home(env):
    td = env.reset()
    start = td["observation", "state"][:3].clone()
    td = run(env, td, S.Move("left", 0.1))
    moved = td["observation", "state"][:3] - start
    assert moved[1] == pytest.approx(-0.1, abs=0.015) and moved[[0, 2]].abs().max() < 0.015
    td = run(env, td, S.Gripper(close=True))
    assert td["observation", "state"][7] < 0.01
    z0 = td["observation", "state"][2].item()
    td = run(env, td, S.Lift(0.08))
    assert td["observation", "state"][2].item() - z0 == pytest.approx(0.08, abs=0.015)
    td = run(env, td, S.ResetHome())
    state = td["observation", "state"]
    assert torch.allclose(state[:3], torch.tensor(S.HOME_POS), atol=0.012)
    assert S.tcp_yaw(state[3:7][None]).abs().item() < 0.06
    assert state[7] > 0.07  # home is open


def test_push_moves_the_object(env):
    td = env.reset()
    blue = env.object_names.index("blue_cube")
    p0 = td["observation", "objects"][blue, :2].clone()
    td = run(env, td, S.Push(blue, "forward", 0.06))
    p1 = td["observation", "objects"][blue, :2]
    assert (p1[0] - p0[0]).item() == pytest.approx(0.06, abs=0.025)
    assert abs((p1[1] - p0[1]).item()) < 0.03


def test_move_down_and_grasp_takes_what_is_below(env):
    td = env.reset()
    red = env.object_names.index("red_cube")
    cube = td["observation", "objects"][red]
    target = torch.tensor([cube[0], cube[1], 0.12])
    td = run(env, td, S.MoveTo(target, yaw=S.grasp_yaw(cube[None]).item(), grip=S.GRIP_OPEN))
    td = run(env, td, S.MoveDownAndGrasp())
    td = run(env, td, S.Lift(0.08))
    assert td["stages", "red_cube_grasped"].item()
    assert td["observation", "objects"][red, 2] > 0.06


def test_bin_places_fill_opposite_corners_first_then_the_rest_in_order():
    bin_row = torch.zeros(12)
    bin_row[:2] = torch.tensor([0.1, -0.1])
    bin_row[3] = 1
    bin_row[7:10] = torch.tensor([0.08, 0.08, 0.0175])
    bin_row[O.SHAPE] = O.SHAPES.index("bin")
    cube = torch.zeros(12)
    cube[3], cube[7:10], cube[O.SHAPE] = 1, 0.02, O.SHAPES.index("cube")
    inner = 0.08 - O.BIN_WALL
    corner = lambda k: bin_row[:2] + torch.tensor(S.BIN_SPOTS[k]) * inner  # noqa: E731

    def spot(*inside_xy):
        held = cube.clone()
        held[:3] = torch.tensor([0.3, 0.2, 0.1])  # in the gripper, outside the bin
        rows = [held, bin_row]
        for xy in inside_xy:
            c = cube.clone()
            c[:2] = xy
            rows.append(c)
        sk = S.PlaceOn(target=1, held=0)
        objects = torch.stack(rows)[None]
        sk._on_start(torch.zeros(1, 8), objects, torch.ones(1, dtype=torch.bool))
        return sk._free_spot_in_bin(objects, objects[:, 1])[0]

    assert torch.allclose(spot(), corner(0))  # empty bin: corner A, not the centre
    # one object anywhere near A (a place that landed 1.5 cm off): always the opposite corner
    for dx, dy in ((0.0, 0.0), (0.015, 0.015), (-0.015, 0.01), (0.01, -0.015)):
        assert torch.allclose(spot(corner(0) + torch.tensor([dx, dy])), corner(1))
    assert torch.allclose(spot(corner(1)), corner(0))
    assert torch.allclose(spot(corner(0), corner(1)), corner(2))
    assert (corner(1) - corner(0)).norm() > 0.09
