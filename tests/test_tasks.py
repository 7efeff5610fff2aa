"""SARL-Bench tasks: registration, layouts, referents, predicates, rewards."""

import itertools

import gymnasium as gym
import pytest
import torch

from sarl_torchrl.envs.maniskill import ManiSkillEnv, registered_horizon
from sarl_torchrl.envs.tasks import TASKS
from sarl_torchrl.envs.tasks import objects as O


def _make(task, **kw):
    return gym.make(task, obs_mode="none", sim_backend="cpu", **kw).unwrapped


def test_at_least_six_sarl_tasks_are_registered():
    from mani_skill.utils.registration import REGISTERED_ENVS

    sarl = [k for k in REGISTERED_ENVS if k.startswith("SARL-")]
    assert len(sarl) >= 6 and set(TASKS) <= set(sarl)
    for task, cls in TASKS.items():
        assert registered_horizon(task) > 0
        doc = cls.__doc__
        for section in ("Task Description", "Randomizations", "Success Conditions", "Horizon"):
            assert section in doc, (task, section)
        assert f"{registered_horizon(task)} base steps" in doc
        assert cls.INSTRUCTION and cls.STAGES


@pytest.mark.parametrize("task", list(TASKS))
def test_layouts_are_collision_free_and_on_the_table(task):
    u = _make(task)
    try:
        specs = u.OBJECTS
        for seed in range(5):
            u.reset(seed=seed)
            for a, b in itertools.combinations(specs, 2):
                d = torch.linalg.norm(u.pos(a.name)[0, :2] - u.pos(b.name)[0, :2])
                assert d >= a.footprint + b.footprint, (seed, a.name, b.name)
            for s in specs:
                assert u.pos(s.name)[0, 2] == pytest.approx(s.rest_z, abs=1e-3)
            info = u.evaluate()
            assert not info["success"].any()
    finally:
        u.close()


def test_object_features_rows():
    u = _make("SARL-HammerToPlateThenGrasp-v3")
    try:
        u.reset(seed=0)
        f = u.object_features()[0]
        hammer = f[u.object_names.index("hammer")]
        assert torch.allclose(hammer[O.POS], u.pos("hammer")[0])
        assert hammer[O.SHAPE] == O.SHAPES.index("bar")
        assert hammer[O.COLOUR] == O.COLOUR_NAMES.index("gray")
        assert torch.allclose(hammer[O.HALF], torch.tensor([0.07, 0.015, 0.015]))
    finally:
        u.close()


def test_spatial_referents():
    u = _make("SARL-RightPlateAndBin-v3")
    try:
        for seed in range(5):
            u.reset(seed=seed)
            assert u.pos("right_plate")[0, 1] > u.pos("left_plate")[0, 1]  # image right is +y
    finally:
        u.close()
    u = _make("SARL-LeftmostCubeToLargestPlate-v3")
    try:
        seen = set()
        for seed in range(8):
            u.reset(seed=seed)
            ys = torch.stack([u.pos(c)[0, 1] for c in ("red_cube", "green_cube", "blue_cube")])
            assert int(u.target_cube[0]) == int(ys.argmin())
            seen.add(int(u.target_cube[0]))
        assert len(seen) > 1  # the referent really changes between episodes
    finally:
        u.close()


def _teleport(u, name, xyz):
    pose = u.actors[name].pose.raw_pose.clone()
    pose[:, :3] = torch.tensor(xyz)
    pose[:, 3:] = torch.tensor([1.0, 0, 0, 0])
    u.actors[name].pose = pose


def _settle(u, steps=15):
    open_gripper = torch.zeros(1, 7)
    open_gripper[0, 6] = 1
    for _ in range(steps):
        out = u.step(open_gripper)
    return out


def test_success_when_cube_placed_on_plate_and_sparse_reward():
    u = _make("SARL-PlaceCubeOnPlate-v2")
    try:
        u.reset(seed=0)
        p = u.pos("green_plate")[0]
        _teleport(u, "red_cube", [float(p[0]), float(p[1]), 0.008 + 0.02 + 0.002])
        _, reward, terminated, _, info = _settle(u)
        assert info["red_cube_on_green_plate"].item() and info["success"].item()
        assert terminated.item() and reward.item() == 1.0
        # On the wrong plate: no success.
        q = u.pos("yellow_plate")[0]
        _teleport(u, "red_cube", [float(q[0]), float(q[1]), 0.032])
        _, reward, _, _, info = _settle(u)
        assert not info["success"].item() and reward.item() == 0.0
    finally:
        u.close()


def test_stage_progress_reward_counts_stages():
    u = _make("SARL-BothCubesInBin-v2", reward_mode="dense")
    try:
        u.reset(seed=0)
        b = u.pos("bin")[0]
        _teleport(u, "red_cube", [float(b[0]) + 0.03, float(b[1]), 0.03])
        _, reward, _, _, info = _settle(u, 20)
        assert info["red_cube_in_bin"].item() and not info["yellow_cube_in_bin"].item()
        assert reward.item() == 1.0  # one stage of two, no success
        _teleport(u, "yellow_cube", [float(b[0]) - 0.03, float(b[1]), 0.03])
        _, reward, _, _, info = _settle(u, 20)
        assert info["success"].item() and reward.item() == 3.0  # two stages + success
        # The green distractor in the bin spoils success.
        _teleport(u, "green_cube", [float(b[0]), float(b[1]) + 0.04, 0.03])
        _, _, _, _, info = _settle(u, 20)
        assert not info["success"].item()
    finally:
        u.close()
    env = ManiSkillEnv("SARL-BothCubesInBin-v2", reward_mode="normalized_dense")
    try:
        r = env.rollout(2)
        assert (r["next", "reward"] >= 0).all() and (r["next", "reward"] <= 1).all()
    finally:
        env.close()


def test_tower_needs_the_right_order():
    u = _make("SARL-StackTower-v2")
    try:
        u.reset(seed=0)
        r = u.pos("red_cube")[0]
        x, y = float(r[0]), float(r[1])
        _teleport(u, "red_cube", [x, y, 0.02])
        _teleport(u, "blue_cube", [x, y, 0.061])  # wrong order: blue on red
        _teleport(u, "green_cube", [x, y, 0.102])
        _, _, _, _, info = _settle(u, 20)
        assert not info["green_on_red"].item() and not info["success"].item()
        _teleport(u, "green_cube", [x, y, 0.061])
        _teleport(u, "blue_cube", [x, y, 0.102])
        _, _, _, _, info = _settle(u, 20)
        assert info["green_on_red"].item() and info["blue_on_green"].item() and info["success"].item()
    finally:
        u.close()


def test_hammer_task_needs_the_ball_lifted_after_the_hammer():
    u = _make("SARL-HammerToPlateThenGrasp-v3")
    try:
        u.reset(seed=0)
        p = u.pos("white_plate")[0]
        _teleport(u, "hammer", [float(p[0]), float(p[1]), 0.008 + 0.015 + 0.002])
        _, _, _, _, info = _settle(u)
        assert info["hammer_on_plate"].item()
        assert not info["ball_grasped"].item() and not info["success"].item()
    finally:
        u.close()


def test_static_reads_displacement_over_the_last_steps_not_solver_velocity():
    """v2's static check: a resting object is static whatever velocity the solver reports; one
    that moved more than STATIC_DISPLACEMENT in the last STATIC_WINDOW control steps is not."""
    from sarl_torchrl.envs.tasks.base import STATIC_DISPLACEMENT, STATIC_WINDOW

    u = _make("SARL-PlaceCubeOnPlate-v2")
    try:
        u.reset(seed=0)
        _settle(u, STATIC_WINDOW + 2)
        assert u.is_static("red_cube").item()
        # The solver's reported velocity plays no part (v1 read it, and stacked cubes jitter).
        u.actors["red_cube"].set_linear_velocity(torch.tensor([[0.05, 0.0, 0.0]]))
        assert u.is_static("red_cube").item()
        # Moved 1 cm (a slide): not static until STATIC_WINDOW steps have passed without motion.
        p = u.pos("red_cube")[0]
        _settle(u, 1)
        _teleport(u, "red_cube", [float(p[0]) + 0.01, float(p[1]), float(p[2])])
        _settle(u, 1)
        assert not u.is_static("red_cube").item()
        _settle(u, STATIC_WINDOW - 2)
        assert not u.is_static("red_cube").item()
        _settle(u, 2)
        assert u.is_static("red_cube").item()
        # A drift below the threshold (what a settled tower does) stays static.
        p = u.pos("red_cube")[0]
        _teleport(u, "red_cube", [float(p[0]) + STATIC_DISPLACEMENT / 4, float(p[1]), float(p[2])])
        _settle(u, 1)
        assert u.is_static("red_cube").item()
        # After a reset the history is the new layout's, not the last episode's.
        u.reset(seed=1)
        assert u.is_static("red_cube").item()
    finally:
        u.close()


def test_a_cube_resting_on_a_cube_in_the_bin_is_in_the_bin():
    """v2: the walls are lower than a cube, so a second cube put in lands on the first; it is in."""
    u = _make("SARL-BothCubesInBin-v2")
    try:
        u.reset(seed=0)
        b = u.pos("bin")[0]
        _teleport(u, "red_cube", [float(b[0]), float(b[1]), 0.03])
        _settle(u, 10)
        _teleport(u, "yellow_cube", [float(b[0]), float(b[1]), float(u.pos("red_cube")[0, 2]) + 0.041])
        _, _, _, _, info = _settle(u, 10)
        assert float(u.pos("yellow_cube")[0, 2]) > 0.05  # on the red cube, above the walls' top
        assert info["red_cube_in_bin"].item() and info["yellow_cube_in_bin"].item() and info["success"].item()
        # The same stack outside the bin is not in it.
        _teleport(u, "red_cube", [float(b[0]) + 0.2, float(b[1]), 0.02])
        _teleport(u, "yellow_cube", [float(b[0]) + 0.2, float(b[1]), 0.061])
        _, _, _, _, info = _settle(u, 10)
        assert not info["red_cube_in_bin"].item() and not info["yellow_cube_in_bin"].item()
    finally:
        u.close()


@pytest.mark.parametrize(
    "task, objects", [("SARL-PlaceCubeOnPlate-v2", ["red_cube"]), ("SARL-LeftmostCubeToLargestPlate-v3", None)]
)
def test_evaluate_asks_the_robot_once_per_object_and_step(task, objects):
    """The stages ask "grasped" and "released" of the same cube; evaluate() computes each once per step,
    afresh at every step, with the robot's own answer (Leftmost, one env: only the target cube)."""
    u = _make(task)
    real, asked = u.agent.is_grasping, []

    def counting(actor, *a, **kw):
        asked.append(actor.name)
        return real(actor, *a, **kw)

    try:
        u.reset(seed=0)
        if objects is None:
            objects = [("red_cube", "green_cube", "blue_cube")[int(u.target_cube[0])]]
        u.agent.is_grasping = counting
        for _ in range(2):
            asked.clear()
            info = u.step(torch.zeros(1, 7))[-1]
            assert sorted(asked) == sorted(objects)
            assert u._grasp_memo is None  # nothing carried to the next step
        grasped = [k for k in info if k.endswith("_grasped")]
        assert grasped and not any(info[k].item() for k in grasped)
        assert not any(real(u.actors[o]).item() for o in objects)
    finally:
        u.close()


def test_all_of_is_the_conjunction_and_stops_asking_once_false():
    u = _make("SARL-PlaceCubeOnPlate-v2")
    try:
        t, f = torch.tensor([True]), torch.tensor([False])
        asked = []

        def ask(v):
            return lambda: (asked.append(v), v)[1]

        assert u.all_of(t, ask(t), ask(t)).item() and len(asked) == 2
        asked.clear()
        assert not u.all_of(t, ask(f), ask(t)).item() and len(asked) == 1  # the last is never asked
        asked.clear()
        assert not u.all_of(f, ask(t)).item() and asked == []
    finally:
        u.close()
