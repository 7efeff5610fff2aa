"""The prompt grammar and grounding model shared by SkillVLA and FlowVLA's demo labels."""

import pytest
import torch

from sarl_torchrl.envs import skills as S
from sarl_torchrl.envs.tasks import objects as O
from sarl_torchrl.vla import grammar as G


def row(x, y, colour, shape, half=0.02, z=None):
    h = (half, half, half) if shape != "plate" else (half, half, 0.004)
    return [x, y, h[2] if z is None else z, 1, 0, 0, 0, *h, O.COLOUR_NAMES.index(colour), O.SHAPES.index(shape)]


@pytest.fixture
def scene():
    objects = torch.tensor(
        [
            row(0.05, -0.10, "red", "cube"),  # 0
            row(0.00, 0.15, "blue", "cube"),  # 1
            row(-0.05, 0.02, "purple", "ball"),  # 2
            row(0.10, -0.15, "white", "plate", 0.045),  # 3 small, left
            row(0.10, 0.20, "white", "plate", 0.075),  # 4 large, right
            row(-0.10, 0.0, "gray", "bar"),  # 5
        ]
    )
    state = torch.tensor([0.0, 0.0, 0.17, 0, 1, 0, 0, S.OPEN_WIDTH])
    return state, objects


@pytest.mark.parametrize(
    "prompt,mode",
    [
        ("pick up the red cube", "pick"),
        ("Grab the blue block.", "pick"),
        ("lift the purple ball", "pick"),
        ("place it on the green plate", "place"),
        ("put it in the bin", "place"),
        ("put the red cube on the green plate", "pick_place"),
        ("push the blue cube to the left", "push"),
        ("move left", "move"),
        ("move the arm forward", "move"),
        ("lift up", "lift"),
        ("move down and grasp", "move_down_grasp"),
        ("open the gripper", "gripper_open"),
        ("close the gripper", "gripper_close"),
        ("", "default"),
        ("hello there", "default"),
    ],
)
def test_modes(prompt, mode):
    assert G.parse(prompt).mode == mode


def test_compound_prompts_follow_only_the_first_clause():
    p = G.parse("move the hammer to the plate, then grasp the purple ball")
    assert p.mode == "pick_place" and p.obj.unknown == ["hammer"] and p.target.shape == "plate"
    p = G.parse("put the red cube on the plate on the right and the blue cube in the bin")
    assert p.mode == "pick_place" and p.obj.colour == "red" and p.target.side == "right"
    assert G.parse("go down and grasp").mode == "move_down_grasp"  # not a compound


def test_grounding_by_colour_shape_side_size(scene):
    state, objects = scene

    def g(text, role="object"):
        parsed = G.parse(f"pick up the {text}").obj if role == "object" else G.parse(f"place it on the {text}").target
        return G.ground(parsed, state, objects, role)

    assert g("red cube") == 0 and g("blue block") == 1 and g("purple sphere") == 2 and g("gray stick") == 5
    assert g("left plate", "target") == 3 and g("plate on the right", "target") == 4
    assert g("small plate", "target") == 3 and g("large plate", "target") == 4
    # a colour that matches nothing is dropped: the nearest cube to the gripper
    assert g("green cube") == 0
    # an unknown object word binds to the most salient (nearest) movable object
    assert g("hammer") == 2
    # superlatives are not in the vocabulary: "largest" is ignored, the nearest plate wins
    assert g("largest plate", "target") == 3


def test_pronoun_is_the_held_object(scene):
    state, objects = scene
    holding = state.clone()
    holding[:3] = objects[5, :3]
    holding[7] = 0.02
    assert G.held_object(holding, objects) == 5
    assert G.held_object(state, objects) is None  # gripper wide open
    prog = G.program(G.parse("place it on the small plate"), holding, objects)
    assert isinstance(prog[0], S.PlaceOn) and prog[0].held == 5 and prog[0].target == 3


def test_two_object_prompt_attends_to_the_nearer_object(scene):
    state, objects = scene
    # red cube (0.05,-0.10) vs large plate (0.10, 0.20): the cube is nearer -> pick, then place
    prog = G.program(G.parse("put the red cube on the large plate"), state, objects)
    assert [type(s) for s in prog] == [S.Pick, S.PlaceOn]
    # blue cube (0, 0.15) vs small plate (0.10,-0.15): equal-ish; move the gripper next to the plate
    near_plate = state.clone()
    near_plate[:2] = torch.tensor([0.10, -0.14])
    prog = G.program(G.parse("put the blue cube on the small plate"), near_plate, objects)
    assert [type(s) for s in prog] == [S.MoveTo, S.Gripper]  # the wrong mode: an empty "place"
    exact = G.program(G.parse("put the blue cube on the small plate"), near_plate, objects, confusions=False)
    assert [type(s) for s in exact] == [S.Pick, S.PlaceOn]
