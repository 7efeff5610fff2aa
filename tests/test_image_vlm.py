"""ImageVLM: perception from rendered pixels only, checked against the privileged object rows."""

from pathlib import Path

import numpy as np
import pytest
import torch

from sarl_torchrl.envs.tasks import objects as O
from sarl_torchrl.vla import grammar as G
from sarl_torchrl.vlm.base import Scene, Turn
from sarl_torchrl.vlm.image import Camera, ImageVLM
from sarl_torchrl.vlm.scripted import SceneVLM

TASKS = (
    "SARL-RightPlateAndBin-v3",
    "SARL-HammerToPlateThenGrasp-v3",
    "SARL-LeftmostCubeToLargestPlate-v3",
    "SARL-PlaceCubeOnPlate-v2",
)


def _truth(objects):
    return sorted((O.COLOUR_NAMES[int(r[O.COLOUR])], O.SHAPES[int(r[O.SHAPE])]) for r in objects)


@pytest.fixture(scope="module")
def renders():
    """{task: [(image, objects, state, instruction)]}: two resets per task, plus one state with a
    cube lifted in the gripper (the oracle's pick) for PlaceCubeOnPlate."""
    from sarl_torchrl.envs.maniskill import ManiSkillEnv
    from sarl_torchrl.envs.oracle import OraclePolicy

    out = {}
    for task in TASKS:
        env = ManiSkillEnv(task, image="on_demand", image_size=256)
        shots = []
        for seed in (3, 4):
            env.set_seed(seed)
            td = env.reset()
            shots.append(
                (env.render_image(), td["observation", "objects"].clone(), td["observation", "state"].clone(), env.instruction)
            )
        if task == "SARL-PlaceCubeOnPlate-v2":
            policy = OraclePolicy(env)
            policy.reset()
            for _ in range(80):
                td = env.step(policy(td))["next"]
                o, s = td["observation", "objects"], td["observation", "state"]
                h = G.held_object(s, o)
                if h is not None and float(o[h, 2]) > 0.06:
                    shots.append((env.render_image(), o.clone(), s.clone(), env.instruction))
                    break
            else:
                raise AssertionError("the oracle never lifted a cube")
        if task == TASKS[0]:
            u = env.unwrapped
            out["_camera"] = {k: v[0].numpy() for k, v in u._sensors["global"].get_params().items()}
        out[task] = shots
        env.close()
    return out


def test_camera_model_matches_the_scene_camera(renders):
    p = renders["_camera"]
    cam = Camera((256, 256))
    np.testing.assert_allclose(cam.K, p["intrinsic_cv"], atol=1e-3)
    np.testing.assert_allclose(cam.R, p["extrinsic_cv"][:, :3], atol=1e-4)
    # A table point back-projects to itself.
    uv = cam.to_image(np.array([[0.05, -0.1, 0.0]]))
    np.testing.assert_allclose(cam.to_table(uv - 0.0, 0.0), [[0.05, -0.1]], atol=1e-6)


def test_perceives_colours_shapes_and_left_right_from_pixels(renders):
    vlm = ImageVLM(noise=0.0)
    exact = 0
    for task in TASKS:
        for image, objects, _state, _ in renders[task][:2]:
            seen = vlm.perceive(image)
            got = sorted((d.colour, d.shape) for d in seen.detections)
            truth = _truth(objects)
            exact += got == truth
            # No colour is made up (a shape may be: a plate mostly hidden behind the hand can look like a bar).
            assert {c for c, _ in got} <= {c for c, _ in truth}, (task, got, truth)
            # Left/right: image left is -y, so the order of table y matches per (colour, shape).
            for key in set(got):
                if got.count(key) != 1 or truth.count(key) != 1 or key[1] == "bin":
                    continue  # (a bin's centre is only roughly seen: the arm hides its far wall)
                d = next(x for x in seen.detections if (x.colour, x.shape) == key)
                r = next(r for r in objects if (O.COLOUR_NAMES[int(r[O.COLOUR])], O.SHAPES[int(r[O.SHAPE])]) == key)
                assert abs(d.xy[1] - float(r[1])) < 0.03 and abs(d.xy[0] - float(r[0])) < 0.04, (task, key, d.xy, r[:2])
            assert seen.held is None, task  # resets: the gripper is empty
    assert exact >= 6, f"only {exact}/8 reset scenes perceived exactly"


def test_two_white_plates_are_ordered_left_to_right(renders):
    vlm = ImageVLM(noise=0.0)
    for image, objects, _, _ in renders["SARL-RightPlateAndBin-v3"][:2]:
        plates = sorted((d for d in vlm.perceive(image).detections if d.shape == "plate"), key=lambda d: d.centroid[0])
        truth = sorted(float(r[1]) for r in objects if O.SHAPES[int(r[O.SHAPE])] == "plate")
        assert len(plates) == 2
        assert plates[0].xy[1] < plates[1].xy[1]  # image left -> smaller y
        np.testing.assert_allclose([p.xy[1] for p in plates], truth, atol=0.03)


def test_sizes_tell_the_largest_plate(renders):
    vlm = ImageVLM(noise=0.0)
    checked = 0
    for image, objects, _, _ in renders["SARL-LeftmostCubeToLargestPlate-v3"][:2]:
        plates = [d for d in vlm.perceive(image).detections if d.shape == "plate"]
        rows = [r for r in objects if O.SHAPES[int(r[O.SHAPE])] == "plate"]
        largest = max(rows, key=lambda r: float(r[O.HALF][0]))
        if float(largest[0]) < -0.1:
            continue  # behind the hand at home: the camera cannot see most of it
        checked += 1
        seen = max(plates, key=lambda d: d.half[0])
        assert abs(seen.xy[1] - float(largest[1])) < 0.03 and abs(seen.half[0] - float(largest[O.HALF][0])) < 0.015
    assert checked


def test_sees_the_cube_in_the_gripper_and_prefers_placing(renders):
    image, objects, state, instr = renders["SARL-PlaceCubeOnPlate-v2"][2]
    held = G.held_object(state, objects)
    vlm = ImageVLM(noise=0.0)
    seen = vlm.perceive(image)
    assert seen.held is not None
    d = seen.detections[seen.held]
    assert (d.colour, d.shape) == (O.COLOUR_NAMES[int(objects[held, O.COLOUR])], "cube")
    top = vlm.propose(image, instr, 2)
    assert all(p.startswith(("place", "put")) for p in top), top
    before = vlm.propose(renders["SARL-PlaceCubeOnPlate-v2"][0][0], instr, 2)
    assert any(p.startswith("pick") for p in before), before


def test_the_gripper_reading_tells_a_grasp_from_an_open_hand(renders):
    image, objects, state, instr = renders["SARL-PlaceCubeOnPlate-v2"][2]  # the oracle holds the red cube up
    vlm = ImageVLM(noise=0.0)
    closed = vlm._perceive(image, Scene(objects, state))
    assert closed.held is not None and closed.detections[closed.held].shape == "cube"
    for width in (0.08, 0.0703, 0.001):  # open, just released, closed on nothing: nothing is held
        s = state.clone()
        s[7] = width
        assert vlm._perceive(image, Scene(objects, s)).held is None, width
        assert vlm.perceive(image).held is not None  # pixels alone still see the grasp
    pixels_only = ImageVLM(noise=0.0, gripper_reading=False)
    s = state.clone()
    s[7] = 0.08
    assert pixels_only._perceive(image, Scene(objects, s)).held is not None
    assert vlm.propose(image, instr, 2, scene=Scene(objects, s)) != vlm.propose(image, instr, 2, scene=Scene(objects, state))
    # Closed on something it cannot see (a reset image, nothing under the hand): places, not picks.
    image0, objects0, state0, _ = renders["SARL-PlaceCubeOnPlate-v2"][0]
    s = state0.clone()
    s[7] = 0.03
    unseen = vlm._perceive(image0, Scene(objects0, s))
    assert unseen.held is None and unseen.closed_on_something
    assert all(p.startswith(("place", "put")) for p in vlm.propose(image0, instr, 2, scene=Scene(objects0, s)))
    assert any(p.startswith("pick") for p in vlm.propose(image0, instr, 2, scene=Scene(objects0, state0)))


def test_proposals_name_only_visible_objects(renders):
    vlm = ImageVLM(noise=1.0, seed=2)
    words = set(O.COLOUR_NAMES)
    for task in TASKS:
        image, objects, _, instr = renders[task][0]
        visible = {d.colour for d in vlm.perceive(image).detections}
        for _ in range(5):
            for p in vlm.propose(image, instr, 8):
                named = set(p.split()) & words
                assert named <= visible | set(instr.split()), (task, p, visible)


def test_select_returns_cache_entries_and_is_deterministic(renders):
    image, objects, state, instr = renders["SARL-HammerToPlateThenGrasp-v3"][0]
    cache = ["pick up the gray bar", "place it on the white plate", "grasp the purple ball", "a demo prompt", "lift up"]
    a, b = ImageVLM(noise=0.5, seed=7), ImageVLM(noise=0.5, seed=7)
    for _ in range(10):
        sa, sb = a.select(image, instr, cache, 3), b.select(image, instr, cache, 3)
        assert sa == sb and len(sa) == 3 and set(sa) <= set(cache)
    assert a.propose(image, instr, 4) == b.propose(image, instr, 4)
    assert a.num_calls == 11


def test_never_reads_the_scene(renders):
    image, objects, state, instr = renders["SARL-RightPlateAndBin-v3"][0]
    lie = torch.zeros(8)
    lie[7] = state[7]  # of the scene it reads the gripper reading only: a lie about the rest changes nothing
    wrong = Scene(torch.zeros(1, 12), lie)
    a, b = ImageVLM(noise=0.4, seed=1), ImageVLM(noise=0.4, seed=1)
    assert a.propose(image, instr, 6) == b.propose(image, instr, 6, scene=wrong)
    assert a.propose(image.permute(1, 2, 0).numpy(), instr, 6) == b.propose(image, instr, 6, scene=Scene(objects, state))
    with pytest.raises(ValueError, match="image"):
        ImageVLM().propose(None, instr, 4, scene=Scene(objects, state))
    with pytest.raises(ValueError, match="image"):
        ImageVLM().select(None, instr, ["lift up"], 1)


def test_agrees_with_scene_vlm_on_clear_scenes(renders):
    image, objects, state, instr = renders["SARL-RightPlateAndBin-v3"][0]
    mine = ImageVLM(noise=0.0).propose(image, instr, 4)
    theirs = SceneVLM(noise=0.0).propose(None, instr, 4, scene=Scene(objects, state))
    assert len(set(mine) & set(theirs)) >= 3, (mine, theirs)


def test_state_dict_round_trip_and_fork(renders):
    image, _, _, instr = renders[TASKS[0]][0]
    vlm = ImageVLM(noise=0.8, seed=5)
    vlm.propose(image, instr, 3)
    state = vlm.state_dict()
    fork = vlm.fork()
    ahead = [vlm.propose(image, instr, 3) for _ in range(3)]
    assert [fork.propose(image, instr, 3) for _ in range(3)] == ahead
    other = ImageVLM(noise=0.8, seed=99)
    other.load_state_dict(state)
    assert other.num_calls == 1
    assert [other.propose(image, instr, 3) for _ in range(3)] == ahead


def test_icl_next_prompt_reads_motion_from_images(renders):
    shots = renders["SARL-PlaceCubeOnPlate-v2"]
    image, _, _, instr = shots[0]
    vlm = ImageVLM(noise=0.0)
    first = vlm.next_prompt(image, instr, [])
    assert vlm._moved(Turn(first, image), image, None) is False
    assert vlm._moved(Turn(first, shots[2][0]), image, None) is True
    assert vlm._moved(Turn(first, None), image, None) is None
    # The same command sent from the same unchanged image looks stuck: after a few tries it changes.
    history = [Turn(first, image)] * 4
    assert vlm.next_prompt(image, instr, history) != first


def test_config_builds_an_image_vlm():
    from omegaconf import OmegaConf

    from sarl_torchrl.factories import make_vlm

    path = Path(__file__).resolve().parents[1] / "sarl_torchrl" / "configs" / "vlm" / "image.yaml"
    cfg = OmegaConf.create({"vlm": OmegaConf.load(path)})
    vlm = make_vlm(cfg, seed=3)
    assert isinstance(vlm, ImageVLM) and vlm.needs_image and vlm.seed == 3 and vlm.noise == 0.3
