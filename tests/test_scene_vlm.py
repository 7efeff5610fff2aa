"""SceneVLM: proposals from the instruction and the visible scene, selection from the cache."""

import pytest
import torch

from sarl_torchrl.envs.tasks import objects as O
from sarl_torchrl.vlm.base import VLM, Scene
from sarl_torchrl.vlm.scripted import SceneVLM, _clauses

INSTR = "move the hammer to the plate, then grasp the purple ball"


def _row(name_shape, colour, x, y, z, half):
    return [x, y, z, 1, 0, 0, 0, *half, O.COLOUR_NAMES.index(colour), O.SHAPES.index(name_shape)]


def hammer_scene(held: bool) -> Scene:
    bar_pos = (0.0, 0.0, 0.12) if held else (0.05, -0.1, 0.02)
    objects = torch.tensor(
        [
            _row("bar", "gray", *bar_pos, (0.08, 0.015, 0.015)),
            _row("ball", "purple", -0.05, 0.12, 0.02, (0.02, 0.02, 0.02)),
            _row("plate", "white", 0.1, 0.1, 0.004, (0.08, 0.08, 0.004)),
            _row("cube", "orange", -0.1, -0.15, 0.02, (0.02, 0.02, 0.02)),
        ]
    )
    state = torch.tensor([0.0, 0.0, 0.12 if held else 0.3, 1, 0, 0, 0, 0.03 if held else 0.08])
    return Scene(objects, state)


def test_instruction_is_decomposed_in_its_own_words():
    assert _clauses(INSTR) == [("move", "hammer", "plate"), ("grasp", "purple ball", None)]
    voc = SceneVLM().vocabulary(INSTR, hammer_scene(False))
    for p in (
        "pick up the hammer",
        "place it on the plate",
        "grasp the purple ball",
        INSTR,  # ungrounded decomposition
        "pick up the gray bar",
        "place it on the white plate",
        "pick up the orange cube",  # what it sees
        "reset to home",
        "open the gripper",
    ):
        assert p in voc, p


def test_gripper_state_flips_pick_and_place_plausibility():
    empty = SceneVLM().vocabulary(INSTR, hammer_scene(False))
    held = SceneVLM().vocabulary(INSTR, hammer_scene(True))
    assert empty["pick up the gray bar"] > empty["place it on the white plate"]
    assert held["place it on the white plate"] > held["pick up the gray bar"]
    top = SceneVLM(noise=0.0).propose(None, INSTR, 2, scene=hammer_scene(True))
    assert all(p.startswith("place") or p.startswith("put") for p in top)


def test_propose_and_select_contract():
    vlm = SceneVLM(noise=0.5, seed=3)
    props = vlm.propose(None, INSTR, 4, scene=hammer_scene(False))
    assert len(props) == 4 and len(set(props)) == 4
    cache = ["pick up the gray bar", "place it on the white plate", "a prompt from a demo", "lift up"]
    for _ in range(20):
        sel = vlm.select(None, INSTR, cache, 3, scene=hammer_scene(False))
        assert len(sel) == 3 and set(sel) <= set(cache)
    assert vlm.num_calls == 21
    with pytest.raises(ValueError, match="scene"):
        vlm.propose(None, INSTR, 4)
    with pytest.raises(ValueError, match="non-empty"):
        vlm.select(None, INSTR, ["", ""], 2, scene=hammer_scene(False))


def test_noise_zero_is_deterministic_and_seeds_reproduce():
    a = [SceneVLM(noise=0.0).propose(None, INSTR, 4, scene=hammer_scene(False)) for _ in range(3)]
    assert a[0] == a[1] == a[2]
    x, y = SceneVLM(noise=1.0, seed=7), SceneVLM(noise=1.0, seed=7)
    assert [x.propose(None, INSTR, 4, scene=hammer_scene(False)) for _ in range(5)] == [
        y.propose(None, INSTR, 4, scene=hammer_scene(False)) for _ in range(5)
    ]
    # Higher noise offers a wider variety of prompts.
    spread = lambda v: len({p for _ in range(50) for p in v.propose(None, INSTR, 4, scene=hammer_scene(False))})  # noqa: E731
    assert spread(SceneVLM(noise=2.0)) > spread(SceneVLM(noise=0.05))


def test_state_dict_restores_its_randomness():
    v = SceneVLM(noise=1.0, seed=1)
    v.propose(None, INSTR, 4, scene=hammer_scene(False))
    saved = v.state_dict()
    after = [v.propose(None, INSTR, 4, scene=hammer_scene(False)) for _ in range(3)]
    w = SceneVLM(noise=1.0, seed=99)
    w.load_state_dict(saved)
    assert [w.propose(None, INSTR, 4, scene=hammer_scene(False)) for _ in range(3)] == after
    assert w.num_calls == 4


def test_a_vlm_returning_foreign_prompts_on_select_is_an_error():
    class Bad(VLM):
        def _propose(self, image, instruction, n, scene):
            return ["x"]

        def _select(self, image, instruction, cache, n, scene):
            return ["not in the cache"]

    with pytest.raises(RuntimeError, match="outside the cache"):
        Bad().select(None, "task", ["a"], 1)


PLATE_BIN = "put the red cube on the plate on the right and the blue cube in the bin"


def plate_bin_scene(red_at, held_red: bool) -> Scene:
    objects = torch.tensor(
        [
            _row("cube", "red", *red_at, (0.02, 0.02, 0.02)),
            _row("cube", "blue", -0.1, 0.0, 0.02, (0.02, 0.02, 0.02)),
            _row("plate", "white", 0.05, 0.15, 0.004, (0.07, 0.07, 0.004)),
            _row("plate", "white", 0.05, -0.15, 0.004, (0.07, 0.07, 0.004)),
            _row("bin", "brown", -0.1, 0.2, 0.017, (0.08, 0.08, 0.017)),
        ]
    )
    state = torch.tensor([*red_at, 1, 0, 0, 0, 0.03]) if held_red else torch.tensor([0.0, 0.0, 0.3, 1, 0, 0, 0, 0.08])
    return Scene(objects, state)


def test_a_held_object_makes_its_instructed_destination_plausible():
    voc = SceneVLM().vocabulary(PLATE_BIN, plate_bin_scene((0.0, 0.0, 0.12), held_red=True))
    assert voc["place it on the plate on the right"] > voc["put it in the bin"]
    assert voc["place it on the right plate"] > voc["put it in the bin"]


def test_an_object_already_where_the_instruction_sends_it_is_rarely_picked_again():
    on_plate = SceneVLM().vocabulary(PLATE_BIN, plate_bin_scene((0.05, 0.15, 0.028), held_red=False))
    on_table = SceneVLM().vocabulary(PLATE_BIN, plate_bin_scene((0.15, -0.02, 0.02), held_red=False))
    assert on_plate["pick up the red cube"] < on_table["pick up the red cube"] - 0.5
    assert on_plate["pick up the blue cube"] == on_table["pick up the blue cube"]


def test_real_vlm_prompt_templates_fill_in():
    from sarl_torchrl.vlm.prompts import fields, read_gripper_m, render

    assert fields("open_ended") == {"instruction", "n", "gripper"} and fields("from_cache") == {
        "instruction",
        "n",
        "cache",
        "gripper",
    }
    text = render("from_cache", INSTR, 2, ["pick up the gray bar", "reset to home"])
    assert INSTR in text and "1. reset to home" in text and '"choices": [<2 numbers' in text
    assert "gripper's fingers" not in text and read_gripper_m(text) is None  # no proprio: no line
    for name in ("open_ended", "from_cache", "icl"):
        text = render(name, INSTR, 2, ["lift up"], ["lift up"], gripper_m=0.0351)
        assert "The gripper's fingers are 35.1 mm apart" in text and read_gripper_m(text) == pytest.approx(0.0351)
    with pytest.raises(ValueError):
        render("from_cache", INSTR, 2)


def test_an_unknown_noun_is_grounded_to_the_object_it_must_mean():
    # "the hammer" is no shape name; the only long thin movable object the instruction does not
    # otherwise name is the gray bar: a VLM looking at the image offers it.
    voc = SceneVLM().vocabulary(INSTR, hammer_scene(False))
    assert voc["pick up the gray bar"] > voc["pick up the orange cube"] + 0.5
    held = SceneVLM().vocabulary(INSTR, hammer_scene(True))
    assert held["place it on the white plate"] > held["place it on the orange cube"]


def test_a_spatial_superlative_is_grounded_to_the_object_it_names():
    # "the leftmost cube" is the cube furthest image-left (-y): a VLM looking at the image names it
    # by its colour, so that attribute prompt is as plausible as the instruction's own words.
    instr = "move the leftmost cube onto the largest plate"
    cubes = [_row("cube", c, 0.0, y, 0.02, (0.02, 0.02, 0.02)) for c, y in (("red", 0.1), ("green", -0.05), ("blue", -0.2))]
    plate = _row("plate", "white", 0.1, 0.0, 0.004, (0.07, 0.07, 0.004))
    scene = Scene(torch.tensor([*cubes, plate]), torch.tensor([0.0, 0.0, 0.3, 1, 0, 0, 0, 0.08]))
    voc = SceneVLM().vocabulary(instr, scene)
    assert voc["pick up the blue cube"] >= voc["pick up the leftmost cube"]
    assert (
        voc["pick up the blue cube"] > voc["pick up the green cube"] + 0.5
        and voc["pick up the green cube"] == voc["pick up the red cube"]
    )
    swapped = Scene(torch.tensor([_row("cube", "red", 0.0, -0.3, 0.02, (0.02, 0.02, 0.02)), *cubes[1:], plate]), scene.state)
    voc = SceneVLM().vocabulary(instr, swapped)  # now the red cube is leftmost
    assert voc["pick up the red cube"] > voc["pick up the blue cube"] + 0.5
