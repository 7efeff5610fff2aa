"""Atomic-skill demos on the pretraining scenes: prompt sampling, chains, family checks.

A demo *chain* starts from a reset (half the time after an unrecorded random arm pose and
gripper state) and runs 3-5 atomic prompts back to back, each from wherever the last one left
the arm: holding an object, objects already on plates, stacked or in the bin. Each prompt is
labelled by the grammar with exact grounding (``SkillVLA(confusions=False)``), so the demos
teach exactly the language :mod:`sarl_torchrl.vla.grammar` documents. A segment is kept only if
its family check passes (filtered behaviour cloning). The same checks score a learned VLA
(:func:`evaluate_families`).

Families: ``pick``, ``place``, ``push``, ``move`` (left/right/forward/backward/down),
``lift``, ``move_down_grasp``, ``gripper`` (open/close), and ``pick_place`` ("put the red cube
on the green plate": one object onto one receptacle, the single motion that robot datasets such
as LIBERO-90 or Bridge count as one task). ``pick_place`` is a minority of the chains
(``PICK_PLACE_SHARE``): a generalist that has seen that motion less often than its parts.
"""

from __future__ import annotations

import random
from dataclasses import dataclass

import torch

from ..envs import skills as S
from ..envs.tasks import objects as O
from . import grammar as G
from .skill import SkillVLA

FAMILIES = ("pick", "place", "push", "move", "lift", "move_down_grasp", "gripper", "pick_place")
MAX_OBJECTS = 6
#: Base steps a segment may take (scripted or learned), and hold steps recorded after it ends.
SEGMENT_BUDGET = 100
PICK_PLACE_BUDGET = 180  # a pick and a place
HOLD_STEPS = 8
#: Share of the segments that start with the gripper empty that are ``pick_place``.
PICK_PLACE_SHARE = 0.12

PICK = ("pick up the {o}", "grasp the {o}", "grab the {o}", "pick the {o} up", "lift the {o}", "take the {o}")
PLACE = ("place it on the {t}", "put it on the {t}", "set it down on the {t}", "drop it on the {t}")
PLACE_BIN = ("put it in the {t}", "place it in the {t}", "drop it into the {t}")
PICK_PLACE = ("put the {o} on the {t}", "place the {o} on the {t}", "set the {o} on the {t}")
PICK_PLACE_BIN = ("put the {o} in the {t}", "place the {o} in the {t}", "drop the {o} into the {t}")
PUSH = ("push the {o} {d}", "push the {o} to the {d}", "slide the {o} {d}")
MOVE = ("move {d}", "move the arm {d}", "go {d}")
LIFT = ("lift up", "lift it up", "raise it up")
MDG = ("move down and grasp", "go down and grasp")
#: Of the targets that a size word can name, the share described by one (when it grounds).
SIZE_WORD_SHARE = 0.5
#: Share of the places, while a bin already holds another object, that go into that bin: the
#: second "put it in the bin" must find a free spot (SARL-Bench's BothCubes), and a uniform
#: target choice showed it in none of 85 places (a 15k-step sample of the v3 data).
OCCUPIED_BIN_SHARE = 0.7
NOUN_SYNONYMS = {
    "cube": ("cube", "block"),
    "ball": ("ball", "sphere"),
    "bar": ("bar", "stick"),
    "plate": ("plate",),
    "bin": ("bin", "basket"),
}


@dataclass
class Segment:
    prompt: str
    family: str
    obj: int | None = None
    target: int | None = None
    direction: str | None = None


def describe(
    rng: random.Random, objects: torch.Tensor, i: int, state: torch.Tensor, role: str, exclude: int | None = None
) -> str | None:
    """A referring expression for row ``i`` that the grammar grounds back to ``i`` (or None).
    A target is grounded excluding ``exclude`` (default: the held object)."""
    shape = O.SHAPES[int(objects[i, O.SHAPE])]
    colour = O.COLOUR_NAMES[int(objects[i, O.COLOUR])]
    noun = rng.choice(NOUN_SYNONYMS[shape])
    same = [j for j in range(objects.shape[0]) if int(objects[j, O.SHAPE]) == int(objects[i, O.SHAPE])]
    options = [f"{colour} {noun}"]
    if len(same) == 1:
        options.append(noun)
    sizes: list[str] = []
    if len(same) > 1 and role == "target":  # size and side words are taught for receptacles
        size = objects[same][:, O.HALF].prod(-1)
        if size.max() > size.min() * 1.2:
            sizes = ["small " + noun, "large " + noun, "big " + noun]
        options += [f"left {noun}", f"right {noun}", f"{noun} on the left", f"{noun} on the right"]
    rng.shuffle(options)
    if sizes:
        # A size word is the only cue that binds the words to the object's size; among the other
        # phrasings it came up for ~1 place in 300 and FlowVLA went to the nearest plate instead.
        rng.shuffle(sizes)
        options = sizes + options if rng.random() < SIZE_WORD_SHARE else options + sizes
    if role == "object":
        exclude = None
    elif exclude is None:
        exclude = G.held_object(state, objects)
    for text in options:
        p = G.parse(f"pick up the {text}") if role == "object" else G.parse(f"place it on the {text}")
        phrase = p.obj if role == "object" else p.target
        if phrase is not None and G.ground(phrase, state, objects, role, exclude=exclude) == i:
            return text
    return None


def bin_holding(objects: torch.Tensor, j: int) -> int | None:
    """Row of the bin that holds object ``j`` (inside its walls, below its rim), or None."""
    for b in range(objects.shape[0]):
        if b == j or O.SHAPES[int(objects[b, O.SHAPE])] != "bin":
            continue
        inner = float(objects[b, O.HALF][0]) - O.BIN_WALL
        top = float(objects[b, 2] + objects[b, O.HALF][2])
        if bool(((objects[j, :2] - objects[b, :2]).abs() <= inner).all()) and float(objects[j, 2]) <= top:
            return b
    return None


def occupied_bins(objects: torch.Tensor, held: int | None) -> list[int]:
    """Rows of the bins that hold an object other than ``held`` (inside the walls, below the rim)."""
    inside = {
        bin_holding(objects, j)
        for j in range(objects.shape[0])
        if j != held and O.SHAPES[int(objects[j, O.SHAPE])] in O.MOVABLE_SHAPES
    }
    return sorted(b for b in inside if b is not None)


def sample_segment(rng: random.Random, state: torch.Tensor, objects: torch.Tensor, push_in_bin: bool = True) -> Segment | None:
    """Choose the next atomic prompt for one env given its current observation.

    ``push_in_bin=False`` never asks to push an object that lies in a bin: the walls stop it
    (the scripted push moved one 5 cm in 7 of 12 tries). Demos keep such requests (a segment
    is kept only if its check passes, so the failures cost time, not data; the shipped
    checkpoint was made that way); scoring leaves them out (:func:`~.pretrain.evaluate_families`)."""
    n = objects.shape[0]
    shapes = [O.SHAPES[int(objects[j, O.SHAPE])] for j in range(n)]
    movable = [j for j in range(n) if shapes[j] in O.MOVABLE_SHAPES]
    held = G.held_object(state, objects)
    r = rng.random()
    if held is not None:
        if r < 0.8:
            targets = [j for j in range(n) if j != held and (shapes[j] in ("plate", "bin") or shapes[j] == "cube")]
            full = occupied_bins(objects, held)
            t = rng.choice(full) if full and rng.random() < OCCUPIED_BIN_SHARE else rng.choice(targets)
            text = describe(rng, objects, t, state, "target")
            if text is None:
                return None
            tpl = PLACE_BIN if shapes[t] == "bin" else PLACE
            return Segment(rng.choice(tpl).format(t=text), "place", obj=held, target=t)
        if r < 0.9:
            return Segment(rng.choice(("open the gripper", "release")), "gripper", direction="open")
        d = rng.choice(("left", "right", "forward", "backward", "up"))
        return Segment(rng.choice(MOVE).format(d=d), "move" if d != "up" else "lift", direction=d)
    if r < PICK_PLACE_SHARE:
        o = rng.choice(movable)
        targets = [j for j in range(n) if j != o and shapes[j] in ("plate", "bin", "cube")]
        if not targets:
            return None
        t = rng.choice(targets)
        obj_text = describe(rng, objects, o, state, "object")
        tgt_text = describe(rng, objects, t, state, "target", exclude=o)
        if obj_text is None or tgt_text is None:
            return None
        tpl = PICK_PLACE_BIN if shapes[t] == "bin" else PICK_PLACE
        return Segment(rng.choice(tpl).format(o=obj_text, t=tgt_text), "pick_place", obj=o, target=t)
    r = (r - PICK_PLACE_SHARE) / (1 - PICK_PLACE_SHARE)  # the rest keeps its proportions
    if r < 0.4:
        o = rng.choice(movable)
        text = describe(rng, objects, o, state, "object")
        return None if text is None else Segment(rng.choice(PICK).format(o=text), "pick", obj=o)
    if r < 0.62:
        free = movable if push_in_bin else [j for j in movable if bin_holding(objects, j) is None]
        if not free:
            return None
        o = rng.choice(free)
        text = describe(rng, objects, o, state, "object")
        d = rng.choice(("left", "right", "forward", "backward"))
        tpl = PUSH if d in ("left", "right") else PUSH[::2]  # "to the left", not "to the forward"
        return None if text is None else Segment(rng.choice(tpl).format(o=text, d=d), "push", obj=o, direction=d)
    if r < 0.75:
        d = rng.choice(("left", "right", "forward", "backward", "down"))
        return Segment(rng.choice(MOVE).format(d=d), "move", direction=d)
    if r < 0.82:
        return Segment(rng.choice(LIFT), "lift", direction="up")
    if r < 0.92:
        return Segment(rng.choice(MDG), "move_down_grasp")
    close = rng.random() < 0.5
    return Segment(
        "close the gripper" if close else rng.choice(("open the gripper", "release")),
        "gripper",
        direction="close" if close else "open",
    )


def check(seg: Segment, s0: torch.Tensor, o0: torch.Tensor, s1: torch.Tensor, o1: torch.Tensor) -> bool:
    """Did the segment do what its prompt asked? (privileged object state, one env)."""
    f = seg.family
    if f == "pick":
        o = o1[seg.obj]
        rest = float(o0[seg.obj, O.HALF][2])
        return bool(o[2] > rest + 0.03) and bool((o[:3] - s1[:3]).norm() < 0.05) and bool(s1[7] > 0.004)
    if f in ("place", "pick_place"):
        o, t = o1[seg.obj], o1[seg.target]
        released = G.held_object(s1, o1) != seg.obj
        shape = O.SHAPES[int(t[O.SHAPE])]
        dxy = (o[:2] - t[:2]).norm()
        if shape == "bin":
            inner = float(t[O.HALF][0]) - O.BIN_WALL
            inside = bool(((o[:2] - t[:2]).abs() <= inner).all()) and bool(o[2] <= t[2] + t[O.HALF][2])
            return inside and released
        tol = float(t[O.HALF][0]) if shape == "plate" else float(t[O.HALF][:2].norm()) * 0.8
        z_goal = float(t[2] + t[O.HALF][2] + o[O.HALF][2])
        return bool(dxy <= tol) and abs(float(o[2]) - z_goal) <= 0.015 and released
    if f == "push":
        d = torch.tensor(S.DIRECTIONS[seg.direction][:2])
        return float(((o1[seg.obj, :2] - o0[seg.obj, :2]) * d).sum()) >= 0.05
    if f in ("move", "lift"):
        d = torch.tensor(S.DIRECTIONS[seg.direction])
        moved = float(((s1[:3] - s0[:3]) * d).sum())
        if seg.direction == "down":  # may stop on the table or an object
            return moved >= 0.03 or float(s1[2]) <= S.MIN_GRASP_Z + 0.02
        return moved >= 0.06
    if f == "move_down_grasp":
        return (
            float(s1[2]) < float(s0[2]) - 0.02
            and float(s1[7]) < S.OPEN_WIDTH - 0.01
            or (float(s0[2]) < 0.04 and float(s1[7]) < S.OPEN_WIDTH - 0.01)
        )
    if f == "gripper":
        return float(s1[7]) > S.OPEN_WIDTH - 0.01 if seg.direction == "open" else float(s1[7]) < S.OPEN_WIDTH - 0.02
    raise ValueError(f"unknown family {f!r}")


def pad_objects(objects: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    n = objects.shape[-2]
    if n > MAX_OBJECTS:
        raise ValueError(f"at most {MAX_OBJECTS} objects, got {n}")
    out = torch.zeros(*objects.shape[:-2], MAX_OBJECTS, objects.shape[-1])
    out[..., :n, :] = objects
    mask = torch.zeros(*objects.shape[:-2], MAX_OBJECTS, dtype=torch.bool)
    mask[..., :n] = True
    return out, mask


def random_start(env, rng: random.Random, td):
    """Unrecorded random arm pose and gripper state (half of the chains start from it)."""
    target = (rng.uniform(-0.15, 0.15), rng.uniform(-0.2, 0.2), rng.uniform(0.06, 0.25))
    grip = S.GRIP_OPEN if rng.random() < 0.6 else S.GRIP_CLOSE
    sk = S.MoveTo(target, yaw=rng.uniform(-1.2, 1.2), grip=grip, tol=0.02)
    state, objects = td["observation", "state"][None], td["observation", "objects"][None]
    sk.start(state, objects)
    for _ in range(60):
        a, done = sk.step(state, objects)
        td["action"] = a[0]
        td = env.step(td)["next"]
        state, objects = td["observation", "state"][None], td["observation", "objects"][None]
        if bool(done[0]):
            break
    return td


def segment_budget(seg: Segment) -> int:
    return PICK_PLACE_BUDGET if seg.family == "pick_place" else SEGMENT_BUDGET


def run_segment(
    env,
    td,
    seg: Segment,
    policy,
    record: list | None,
    budget: int | None = None,
    chunk: int = 1,
    hold: int = HOLD_STEPS,
    exec_noise: float = 0.0,
    gen: torch.Generator | None = None,
):
    """Run one prompt with ``policy`` (a VLA) for up to ``budget`` steps (default: the family's
    :func:`segment_budget`); return (td, ok, steps).

    ``exec_noise`` > 0 executes each action with Gaussian noise of that std on its 6 pose dims
    while ``record`` keeps the clean action (DART-style noise injection): the closed-loop
    scripted skills then label states off their own path with the correction back to it, which
    a cloned policy needs once its own errors have moved it there (a place that drifts 2 cm off
    a cube in descent)."""
    budget = segment_budget(seg) if budget is None else int(budget)
    s0, o0 = td["observation", "state"].clone(), td["observation", "objects"].clone()
    policy.reset()
    scripted = isinstance(policy, SkillVLA)
    steps, extra, plan, plan_k = 0, 0, None, 0
    while steps < budget:
        if plan is None or plan_k >= plan.shape[0]:
            plan = policy.act(td["observation", "state"][None], td["observation", "objects"][None], [seg.prompt])[0][:chunk]
            plan_k = 0
        a = plan[plan_k]
        plan_k += 1
        if record is not None:
            record.append((td["observation", "state"].clone(), td["observation", "objects"].clone(), a.clone()))
        if exec_noise > 0:
            a = a.clone()
            a[:6] = (a[:6] + exec_noise * torch.randn(6, generator=gen).to(a)).clamp(-1, 1)
        td["action"] = a
        td = env.step(td)["next"]
        steps += 1
        if bool(td["done"]):
            break
        if scripted and seg.family == "push" and record is not None:
            sk = policy.active_skill(0)
            if isinstance(sk, S.Push) and bool(sk.pushed[0]):
                break  # demos end with the push: see hold_steps
        if scripted and policy.program_done()[0]:
            extra += 1
            if extra > hold:
                break
    ok = check(seg, s0, o0, td["observation", "state"], td["observation", "objects"])
    return td, ok, steps


def hold_steps(seg: Segment) -> int:
    """Hold steps recorded after a segment. None after relative motions: "move left" has no
    observable end (a stateless VLA cannot tell "about to move" from "just moved"), so its demos
    teach the motion, not a stop. A push is the same: its 10 cm are counted from where the
    object *started*, which a later observation does not show, so push demos stop when the
    push does (no retreat, no hold); the scripted retreat taught "rise" and "keep pushing" from
    the same observation, and the learned policy bobbed up and down behind the object."""
    return 0 if seg.family in ("move", "lift", "push") else HOLD_STEPS
