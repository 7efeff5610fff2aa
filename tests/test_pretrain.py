"""FlowVLA pretraining: chunk labels, demo family checks, the demo generator, the CLI."""

import json
import random

import pytest
import torch
from tensordict import TensorDict

from sarl_torchrl.envs import skills as S
from sarl_torchrl.vla import demos as D
from sarl_torchrl.vla.pretrain import chunk_targets


def test_chunk_targets_stay_in_segment_then_hold():
    action = torch.arange(5 * 7, dtype=torch.float32).view(5, 7)
    segment = torch.tensor([0, 0, 0, 1, 1])
    out = chunk_targets(action, segment, 3)
    assert out.shape == (5, 3, 7)
    assert torch.equal(out[0], action[0:3])
    # step 1: actions 1, 2 of segment 0, then hold (zero pose, last gripper of segment 0)
    assert torch.equal(out[1, :2], action[1:3])
    assert torch.equal(out[1, 2, :6], torch.zeros(6)) and out[1, 2, 6] == action[2, 6]
    assert torch.equal(out[3, :2], action[3:5]) and out[3, 2, 6] == action[4, 6]
    assert torch.equal(out[4, 1:, :6], torch.zeros(2, 6))


def _state(pos, width=S.OPEN_WIDTH):
    return torch.tensor([*pos, 0, 1, 0, 0, width])


def test_family_checks_by_hand():
    o0 = torch.zeros(2, 12)
    o0[:, 7:10] = 0.02
    o0[1, 11] = 3  # a plate
    o0[1, 7:10] = torch.tensor([0.06, 0.06, 0.004])
    o0[0, :3] = torch.tensor([0.0, 0.0, 0.02])
    o0[1, :3] = torch.tensor([0.1, 0.1, 0.004])
    s0 = _state([0, 0, 0.17])
    lifted = o0.clone()
    lifted[0, 2] = 0.12
    assert D.check(D.Segment("pick up the cube", "pick", obj=0), s0, o0, _state([0, 0, 0.12], 0.04), lifted)
    assert not D.check(D.Segment("pick up the cube", "pick", obj=0), s0, o0, _state([0, 0, 0.12], 0.04), o0)
    placed = o0.clone()
    placed[0, :3] = torch.tensor([0.11, 0.09, 0.004 + 0.004 + 0.02])
    assert D.check(D.Segment("place it on the plate", "place", obj=0, target=1), s0, o0, _state([0.1, 0.1, 0.2]), placed)
    assert not D.check(D.Segment("place it on the plate", "place", obj=0, target=1), s0, o0, _state([0.1, 0.1, 0.2]), o0)
    assert D.check(D.Segment("move left", "move", direction="left"), s0, o0, _state([0, -0.08, 0.17]), o0)
    assert not D.check(D.Segment("move left", "move", direction="left"), s0, o0, _state([0, 0.08, 0.17]), o0)
    pushed = o0.clone()
    pushed[0, 0] += 0.07
    assert D.check(D.Segment("push the cube forward", "push", obj=0, direction="forward"), s0, o0, s0, pushed)
    assert D.check(D.Segment("close the gripper", "gripper", direction="close"), s0, o0, _state([0, 0, 0.17], 0.0), o0)


def test_describe_round_trips_through_the_grammar():
    from sarl_torchrl.envs.tasks import objects as O
    from sarl_torchrl.vla import grammar as G

    rng = random.Random(0)
    objects = torch.zeros(4, 12)
    objects[:, 7:10] = torch.tensor([[0.02] * 3, [0.02] * 3, [0.045, 0.045, 0.004], [0.075, 0.075, 0.004]])
    objects[:, 11] = torch.tensor([0, 0, 3, 3], dtype=torch.float32)  # two cubes, two white plates
    objects[:, 10] = torch.tensor([O.COLOUR_NAMES.index(c) for c in ("red", "blue", "white", "white")], dtype=torch.float32)
    objects[:, 1] = torch.tensor([-0.1, 0.1, -0.15, 0.15])
    state = _state([0, 0, 0.17])
    for i, role in [(0, "object"), (1, "object"), (2, "target"), (3, "target")]:
        for _ in range(6):
            text = D.describe(rng, objects, i, state, role)
            assert text is not None
            p = G.parse(f"pick up the {text}").obj if role == "object" else G.parse(f"place it on the {text}").target
            assert G.ground(p, state, objects, role) == i, text
    # objects are named by colour (and shape), receptacles also by side or size
    texts = {D.describe(rng, objects, 3, state, "target") for _ in range(40)}
    assert any("right" in t for t in texts) and any(w in t for t in texts for w in ("large", "big"))


def test_describe_names_a_size_nameable_target_by_size_half_the_time():
    from sarl_torchrl.envs.tasks import objects as O

    objects = torch.zeros(3, 12)
    objects[:, 7:10] = torch.tensor([[0.045, 0.045, 0.004], [0.06, 0.06, 0.004], [0.075, 0.075, 0.004]])
    objects[:, 11] = 3  # three white plates, sizes small < medium < large
    objects[:, 10] = O.COLOUR_NAMES.index("white")
    objects[:, 1] = torch.tensor([-0.15, 0.0, 0.15])
    rng = random.Random(1)
    texts = [D.describe(rng, objects, 2, _state([0, 0, 0.17]), "target") for _ in range(400)]
    share = sum(t.split()[0] in ("large", "big") for t in texts) / len(texts)
    assert abs(share - D.SIZE_WORD_SHARE) < 0.08, share
    # the medium plate has no size word that grounds to it, so it is never called small or large
    mids = {D.describe(rng, objects, 1, _state([0, 0, 0.17]), "target") for _ in range(100)}
    assert not any(t.split()[0] in ("small", "large", "big") for t in mids)


class _RecordingEnv:
    """A stand-in env that records the executed actions and never ends."""

    def __init__(self, state, objects):
        self.executed = []
        self.td = TensorDict({"observation": {"state": state, "objects": objects}, "done": torch.tensor(False)})

    def step(self, td):
        self.executed.append(td["action"].clone())
        return TensorDict({"next": self.td.clone()})


class _ConstantPolicy:
    def __init__(self, action):
        self.action = action

    def reset(self):
        pass

    def act(self, state, objects, prompts, noise=None, image=None):
        return self.action.expand(state.shape[0], 10, 7).clone()


def test_run_segment_exec_noise_perturbs_execution_but_records_clean_labels():
    o0 = torch.zeros(1, 12)
    o0[:, 7:10] = 0.02
    s0 = _state([0, 0, 0.17])
    clean = torch.tensor([0.5, -0.2, 0.0, 0.0, 0.0, 0.0, 1.0])
    seg = D.Segment("move left", "move", direction="left")
    for noise in (0.0, 0.1):
        env, rec = _RecordingEnv(s0, o0), []
        D.run_segment(
            env,
            env.td.clone(),
            seg,
            _ConstantPolicy(clean),
            rec,
            budget=200,
            exec_noise=noise,
            gen=torch.Generator().manual_seed(0),
        )
        labels, executed = torch.stack([r[2] for r in rec]), torch.stack(env.executed)
        assert torch.equal(labels, clean.expand(200, 7))  # labels never carry the noise
        dev = executed - labels
        assert torch.equal(dev[:, 6], torch.zeros(200))  # the gripper command is never perturbed
        if noise == 0:
            assert torch.equal(dev, torch.zeros(200, 7))
        else:
            assert abs(dev[:, :6].std().item() - noise) < 0.02 and executed.abs().max() <= 1


@pytest.mark.slow
def test_pretrain_cli_smoke(tmp_path):
    from sarl_torchrl.cli import main

    out = tmp_path / "pv"
    rc = main(
        [
            "pretrain-vla",
            f"out={out}",
            "data.steps=400",
            "data.workers=1",
            "train.steps=20",
            "data.pick_place_keep=1.0",
            "eval.per_family=1",
            "data.scenes=[SARL-Pretrain-A-v1]",
        ]
    )
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["demo_steps"] >= 400 and (out / "flow_vla.safetensors").exists()
    assert set(summary["family_success"]) <= set(D.FAMILIES) and len(summary["family_success"]) >= 5
    assert (out / "train_loss.csv").read_text().startswith("step,loss")
    assert summary["config"]["data"]["exec_noise"] > 0  # the chains are recorded with execution noise
    # eval.checkpoint: score that checkpoint only (no demos, no training)
    scored = tmp_path / "score"
    rc = main(
        [
            "pretrain-vla",
            f"out={scored}",
            f"eval.checkpoint={out / 'flow_vla.safetensors'}",
            "eval.per_family=1",
            "eval.noise_temperature=0",
            "data.scenes=[SARL-Pretrain-A-v1]",
        ]
    )
    assert rc == 0
    s2 = json.loads((scored / "summary.json").read_text())
    assert s2["method"] == "flow_vla_score" and not (scored / "demos.pt").exists() and not (scored / "train_loss.csv").exists()
    assert s2["vla_checkpoint"] and set(s2["family_success"]) <= set(D.FAMILIES)


def _scene_rows():
    from sarl_torchrl.envs.tasks import objects as O

    objects = torch.zeros(4, 12)
    objects[:, 7:10] = torch.tensor([[0.02] * 3, [0.02] * 3, [0.06, 0.06, 0.004], [0.1, 0.1, 0.04]])
    objects[:, 11] = torch.tensor([0, 0, 3, O.SHAPES.index("bin")], dtype=torch.float32)
    objects[:, 10] = torch.tensor([O.COLOUR_NAMES.index(c) for c in ("red", "blue", "green", "brown")], dtype=torch.float32)
    objects[:, :3] = torch.tensor([[0.0, -0.1, 0.02], [0.05, 0.1, 0.02], [-0.1, 0.2, 0.004], [0.1, -0.2, 0.04]])
    return objects


def test_pick_place_segments_name_both_objects_and_parse_as_pick_place():
    from sarl_torchrl.vla import grammar as G

    objects, state = _scene_rows(), _state([0, 0, 0.17])
    rng = random.Random(1)
    segs = [D.sample_segment(rng, state, objects) for _ in range(400)]
    pp = [s for s in segs if s is not None and s.family == "pick_place"]
    share = len(pp) / len(segs)
    assert 0.5 * D.PICK_PLACE_SHARE < share < 2 * D.PICK_PLACE_SHARE
    for s in pp:
        p = G.parse(s.prompt)
        assert p.mode == "pick_place", s.prompt
        obj = G.ground(p.obj, state, objects, "object")
        assert obj == s.obj and G.ground(p.target, state, objects, "target", exclude=obj) == s.target, s.prompt
        assert D.segment_budget(s) == D.PICK_PLACE_BUDGET
    # held: only atomic place prompts ("it"), never a second pick_place
    held_state = _state([0.0, -0.1, 0.03], 0.04)
    assert all(s is None or s.family != "pick_place" for s in (D.sample_segment(rng, held_state, objects) for _ in range(100)))


def test_pick_place_check_is_the_place_check():
    objects, s0 = _scene_rows(), _state([0, 0, 0.17])
    seg = D.Segment("put the red cube on the green plate", "pick_place", obj=0, target=2)
    placed = objects.clone()
    placed[0, :3] = torch.tensor([-0.09, 0.19, 0.004 + 0.004 + 0.02])
    assert D.check(seg, s0, objects, _state([-0.1, 0.2, 0.2]), placed)
    assert not D.check(seg, s0, objects, _state([-0.1, 0.2, 0.2]), objects)
    assert not D.check(seg, s0, objects, _state([-0.09, 0.19, 0.028], 0.04), placed)  # still holding it


@pytest.mark.slow
def test_push_demos_end_with_the_push():
    """No retreat and no hold after a push: the push's end is not observable (see hold_steps)."""
    from sarl_torchrl.envs.maniskill import ManiSkillEnv
    from sarl_torchrl.envs.tasks import objects as O
    from sarl_torchrl.vla.skill import SkillVLA

    env = ManiSkillEnv("SARL-Pretrain-A-v1")
    try:
        env.set_seed(3)
        td = env.reset()
        objects = td["observation", "objects"]
        cube = next(i for i in range(objects.shape[0]) if O.SHAPES[int(objects[i, O.SHAPE])] == "cube")
        text = D.describe(random.Random(0), objects, cube, td["observation", "state"], "object")
        seg = D.Segment(f"push the {text} to the left", "push", obj=cube, direction="left")
        rec: list = []
        td, ok, steps = D.run_segment(env, td, seg, SkillVLA(confusions=False), rec, hold=D.hold_steps(seg))
        assert ok and D.hold_steps(seg) == 0 and len(rec) == steps
        last_z = float(rec[-1][0][2])
        assert last_z < float(objects[cube, 2]) + 0.03  # still at pushing height, not rising away
        assert float(td["observation", "objects"][cube, 1] - objects[cube, 1]) < -0.05
    finally:
        env.close()


def test_keep_family_share_thins_whole_segments_of_one_family():
    from sarl_torchrl.vla.pretrain import keep_family_share

    pp, pick = D.FAMILIES.index("pick_place"), D.FAMILIES.index("pick")
    segment = torch.arange(10).repeat_interleave(3)  # 10 segments of 3 steps
    family = torch.where(segment % 2 == 0, pp, pick)  # 5 pick_place, 5 pick
    ds = {"data": {"segment": segment, "family": family, "action": torch.randn(30, 7)}, "prompts": ["a"]}
    out = keep_family_share(ds, "pick_place", 0.4, seed=0)["data"]
    kept_pp = out["segment"][out["family"] == pp].unique()
    assert len(kept_pp) == 2 and all(int((out["segment"] == s).sum()) == 3 for s in kept_pp)  # whole segments
    assert torch.equal(out["segment"][out["family"] == pick], segment[family == pick])  # others untouched
    assert torch.equal(keep_family_share(ds, "pick_place", 0.4, seed=0)["data"]["segment"], out["segment"])  # seeded
    assert keep_family_share(ds, "pick_place", 1.0, seed=0) is ds
    assert not (keep_family_share(ds, "pick_place", 0.0, seed=0)["data"]["family"] == pp).any()
    with pytest.raises(ValueError, match="keep"):
        keep_family_share(ds, "pick_place", 1.5, seed=0)


def _bin_scene_objects():
    """A held red cube at the TCP, a yellow cube inside a bin, a green plate."""
    from sarl_torchrl.envs.tasks import objects as O

    objects = torch.zeros(4, 12)
    objects[:, 3] = 1  # identity quaternions
    rows = [
        ("cube", "red", (0.0, 0.0, 0.12), (0.02, 0.02, 0.02)),
        ("cube", "yellow", (0.11, 0.12, 0.025), (0.02, 0.02, 0.02)),
        ("bin", "brown", (0.1, 0.1, 0.0175), (0.08, 0.08, 0.0175)),
        ("plate", "green", (-0.1, -0.1, 0.004), (0.06, 0.06, 0.004)),
    ]
    for i, (shape, colour, pos, half) in enumerate(rows):
        objects[i, :3] = torch.tensor(pos)
        objects[i, 7:10] = torch.tensor(half)
        objects[i, O.COLOUR] = O.COLOUR_NAMES.index(colour)
        objects[i, O.SHAPE] = O.SHAPES.index(shape)
    return objects, _state([0.0, 0.0, 0.12], 0.04)


def test_occupied_bins_sees_an_object_inside_the_walls_only():
    objects, state = _bin_scene_objects()
    assert D.occupied_bins(objects, held=0) == [2]
    assert D.occupied_bins(objects, held=1) == []  # the only object inside is the held one
    outside = objects.clone()
    outside[1, :2] = torch.tensor([0.3, 0.12])
    assert D.occupied_bins(outside, held=0) == []
    above = objects.clone()
    above[1, 2] = 0.08  # over the bin, above its rim
    assert D.occupied_bins(above, held=0) == []


def test_places_go_into_an_occupied_bin_at_the_set_share():
    objects, state = _bin_scene_objects()
    rng = random.Random(0)
    segs = [D.sample_segment(rng, state, objects) for _ in range(3000)]
    places = [s for s in segs if s is not None and s.family == "place"]
    assert all(s.obj == 0 for s in places)
    share = sum(s.target == 2 for s in places) / len(places)
    # the bias, plus a uniform draw over the 3 targets (two cubes' worth: yellow cube, bin, plate)
    expected = D.OCCUPIED_BIN_SHARE + (1 - D.OCCUPIED_BIN_SHARE) / 3
    assert abs(share - expected) < 0.04, share
    empty = objects.clone()
    empty[1, :2] = torch.tensor([0.3, -0.2])
    places = [s for s in (D.sample_segment(rng, state, empty) for _ in range(3000)) if s is not None and s.family == "place"]
    assert abs(sum(s.target == 2 for s in places) / len(places) - 1 / 3) < 0.04


def test_bin_scenes_sometimes_start_with_an_object_resting_in_the_bin():
    import gymnasium as gym

    from sarl_torchrl.envs.tasks import pretrain_scenes as PS

    u = gym.make("SARL-Pretrain-C-v1", obs_mode="none", sim_backend="cpu").unwrapped
    try:
        movable = [s.name for s in u.OBJECTS if s.shape in ("cube", "ball")]
        filled, layouts = 0, {}
        for seed in range(20):
            u.reset(seed=seed)
            inside = [n for n in movable if bool(u.is_in_bin(n, "brown_bin")[0])]
            assert len(inside) <= 1
            layouts[seed] = u.object_features().clone()
            if inside:
                filled += 1
                for _ in range(20):  # it rests there: no fall through the floor, no pop out
                    u.step(torch.zeros(1, 7))
                assert bool(u.is_in_bin(inside[0], "brown_bin")[0])
                assert float(u.pos(inside[0])[0, 2]) > 0
        assert abs(filled / 20 - PS.PREFILL_BIN_PROB) <= 0.25, filled
        u.reset(seed=3)
        assert torch.allclose(u.object_features(), layouts[3])  # drawn from the episode RNG
    finally:
        u.close()


def test_scoring_never_asks_to_push_an_object_lying_in_a_bin():
    objects, _ = _bin_scene_objects()  # row 1 rests in the bin (row 2)
    objects[0, :3] = torch.tensor([0.0, 0.0, 0.02])  # the red cube on the table, not held
    empty = _state([-0.2, 0.2, 0.2], 0.04)
    assert D.bin_holding(objects, 1) == 2 and D.bin_holding(objects, 0) is None
    rng = random.Random(0)

    def pushed(**kw):
        segs = [D.sample_segment(rng, empty, objects, **kw) for _ in range(2000)]
        return {s.obj for s in segs if s is not None and s.family == "push"}

    assert 1 in pushed()  # demos keep them (filtered by the check)
    assert pushed(push_in_bin=False) == {0}


def test_a_scored_segment_is_one_vla_transform_decision_equal_to_the_segment_loop():
    """FlowVLA's per-family scoring runs each held-out segment as one VLATransform decision; that
    gives the same steps, check and final state as the hand-written segment loop did."""
    import random

    from sarl_torchrl.envs.maniskill import ManiSkillEnv
    from sarl_torchrl.envs.tasks.pretrain_scenes import PRETRAIN_SCENES
    from sarl_torchrl.vla.flow import FlowVLA
    from sarl_torchrl.vla.pretrain import score_segment, segment_stepper

    scene = sorted(PRETRAIN_SCENES)[0]
    env = ManiSkillEnv(scene)
    checked = 0
    try:
        for seed in range(3):
            rng = random.Random(seed)
            env.set_seed(1000 + seed)
            td = env.reset()
            seg = D.sample_segment(rng, td["observation", "state"], td["observation", "objects"])
            if seg is None:
                continue
            results = []
            for how in ("loop", "decision"):
                env.set_seed(1000 + seed)
                td = env.reset()
                vla = FlowVLA.load(seed=7)
                if how == "loop":
                    out, ok, steps = D.run_segment(env, td, seg, vla, None, budget=60, chunk=5, hold=0)
                else:
                    out, ok, steps = score_segment(segment_stepper(env, vla, 60, 5), td, seg)
                results.append((ok, steps, out["observation", "state"].clone()))
            (ok_a, n_a, s_a), (ok_b, n_b, s_b) = results
            assert (ok_a, n_a) == (ok_b, n_b) and torch.allclose(s_a, s_b, atol=1e-6), (seg, results)
            checked += 1
    finally:
        env.close()
    assert checked >= 2


def test_init_from_starts_from_a_checkpoint_with_other_yaw_features_and_refuses_another_architecture():
    """`train.init_from`: v5 is fine-tuned from v4 (same FlowNet, yaw features by symmetry)."""
    from safetensors.torch import load_file

    from sarl_torchrl.vla.flow import DEFAULT_CHECKPOINT, FlowNet, checkpoint_digest
    from sarl_torchrl.vla.pretrain import init_weights

    kw = dict(chunk_size=10, d_model=128, layers=2, heads=4, head_hidden=512, rel_scale=20.0)
    net = FlowNet(**kw, yaw_features="symmetric")
    assert init_weights(net, "flow_vla.safetensors") == checkpoint_digest(DEFAULT_CHECKPOINT)
    theirs = load_file(str(DEFAULT_CHECKPOINT))
    assert all(torch.equal(v, theirs[k]) for k, v in net.state_dict().items())
    with pytest.raises(ValueError, match=r"differs from model\.\* in \['d_model'"):
        init_weights(FlowNet(**{**kw, "d_model": 64}), "flow_vla.safetensors")
    with pytest.raises(FileNotFoundError, match="init_from"):
        init_weights(net, "no_such_checkpoint.safetensors")
