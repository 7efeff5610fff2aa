"""The prompt grammar our VLAs understand, and the grounding model that binds words to objects.

One module because both VLAs share it: :class:`~sarl_torchrl.vla.skill.SkillVLA` executes a parse
directly, and :mod:`~sarl_torchrl.vla.pretrain` uses the same parse (with exact grounding) to
label FlowVLA's demos, so "the prompts FlowVLA was taught" and "the prompts SkillVLA knows" are
the same language.

**Vocabulary.** Colours: the SARL-Bench colours (``grey`` = ``gray``). Nouns: cube/block,
ball/sphere, bar/stick/rod, plate/dish, bin/basket/container. Modifiers: ``left``/``right``
(as an adjective or "on the left/right"), ``small``/``little``, ``large``/``big``. Verbs: pick
(pick, grasp, grab, take, lift + object), place (place, put, set, drop, move, stack + target),
push (push, slide), motion (move/go + left/right/forward/backward/up/down), ``lift up``,
``move down and grasp``, gripper (open/close the gripper, release).

**Grounding model** (what happens with words outside that vocabulary, documented so results
can be read):

- *Unknown object word* (e.g. "hammer", "leftmost", "largest"): unknown head nouns do not
  filter; the phrase binds to the most salient candidate, i.e. the movable object (or, as a
  target, the receptacle) nearest to the gripper. Unknown modifiers are ignored.
- *A colour that matches nothing* is dropped; a noun that matches nothing falls back to any
  movable object.
- *Ties* (several objects fit) go to the one nearest to the gripper (xy).
- *"it"* is the held object (the movable object between the fingers), else the nearest one.
- *Two objects in one prompt* ("put the red cube on the green plate") while not holding the
  first: the policy attends to whichever named object is nearer to the gripper. If that is the
  object, it picks it and places it on the target; if it is the target, it reaches over the
  target and opens the gripper with nothing in it (a wrong mode, as real VLAs fall into).
- *Compound prompts* (", then", "and" before another clause, ","): only the first clause is
  followed.
- *No verb and no object*: picks up the nearest movable object (its most common behaviour).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import torch

from ..envs import skills as S
from ..envs.tasks import objects as O

COLOUR_WORDS = {c: c for c in O.COLOUR_NAMES} | {"grey": "gray"}
NOUNS = {
    "cube": "cube",
    "cubes": "cube",
    "block": "cube",
    "blocks": "cube",
    "ball": "ball",
    "balls": "ball",
    "sphere": "ball",
    "bar": "bar",
    "stick": "bar",
    "rod": "bar",
    "plate": "plate",
    "plates": "plate",
    "dish": "plate",
    "bin": "bin",
    "basket": "bin",
    "container": "bin",
}
SIDES = {"left": "left", "right": "right"}
SIZES = {"small": "small", "little": "small", "large": "large", "big": "large"}
PICK_VERBS = {"pick", "grasp", "grab", "take", "lift"}
PLACE_VERBS = {"place", "put", "set", "drop", "move", "stack"}
PUSH_VERBS = {"push", "slide"}
MOTION_VERBS = {"move", "go"}
PREPOSITIONS = {"on", "onto", "in", "into", "to", "inside", "over", "atop", "toward", "towards"}
PRONOUNS = {"it", "this", "that"}
FILLER = {"the", "a", "an", "up", "of", "both", "please", "object", "one", "arm", "hand", "robot", "gripper"}
MOTIONS = {"left", "right", "forward", "backward", "back", "up", "down"}


@dataclass
class Phrase:
    """A noun phrase: what the words say about one object."""

    colour: str | None = None
    shape: str | None = None
    side: str | None = None
    size: str | None = None
    pronoun: bool = False
    unknown: list[str] = field(default_factory=list)

    @property
    def empty(self) -> bool:
        return not (self.colour or self.shape or self.side or self.size or self.pronoun or self.unknown)


@dataclass
class Parse:
    """What a prompt asks for. ``mode`` is one of pick, place, pick_place, push, move, lift,
    move_down_grasp, gripper_open, gripper_close, default."""

    mode: str
    obj: Phrase | None = None
    target: Phrase | None = None
    direction: str | None = None


def normalize(prompt: str) -> list[str]:
    text = prompt.lower().replace(",", " , ")
    text = re.sub(r"[^a-z, ]", " ", text)
    return text.split()


def first_clause(words: list[str]) -> list[str]:
    """Compound prompts: keep the first clause (see the grounding model)."""
    out: list[str] = []
    for i, w in enumerate(words):
        if w in (",", "then"):
            break
        if w == "and" and out:
            nxt = words[i + 1] if i + 1 < len(words) else ""
            prev_motion = out[-1] in MOTIONS
            if not (prev_motion and nxt == "grasp"):  # "move down and grasp" is one skill
                break
        out.append(w)
    return out


def _phrase(words: list[str]) -> Phrase:
    p = Phrase()
    for w in words:
        if w in COLOUR_WORDS:
            p.colour = COLOUR_WORDS[w]
        elif w in NOUNS:
            p.shape = NOUNS[w]
        elif w in SIDES:
            p.side = SIDES[w]
        elif w in SIZES:
            p.size = SIZES[w]
        elif w in PRONOUNS:
            p.pronoun = True
        elif w not in FILLER:
            p.unknown.append(w)
    return p


def parse(prompt: str) -> Parse:
    """Parse one prompt into a :class:`Parse` (never raises: unknown text gets a mode too)."""
    words = first_clause(normalize(prompt))
    if not words:
        return Parse("default")
    text = " ".join(words)
    if re.search(r"\b(move|go) down and grasp\b", text):
        return Parse("move_down_grasp")
    if re.fullmatch(r"(open|release)( the)?( gripper| it)?|release", text):
        return Parse("gripper_open")
    if re.fullmatch(r"close( the)?( gripper)?", text):
        return Parse("gripper_close")
    if re.fullmatch(r"(lift|raise)( it)? up|raise|lift|(move|go) up", text):
        return Parse("lift")
    verb_i = next((i for i, w in enumerate(words) if w in PICK_VERBS | PLACE_VERBS | PUSH_VERBS | MOTION_VERBS), None)
    verb = words[verb_i] if verb_i is not None else None
    rest = words[verb_i + 1 :] if verb_i is not None else words
    # Split the rest at prepositions: [object words] (prep [target words])...
    segments: list[list[str]] = [[]]
    for w in rest:
        if w in PREPOSITIONS:
            segments.append([])
        else:
            segments[-1].append(w)
    obj_words, targets = segments[0], []
    for seg in segments[1:]:
        if targets and seg and set(seg) <= {"the"} | set(SIDES):  # "the plate on the right"
            targets[-1] += [w for w in seg if w in SIDES]
        else:
            targets.append(seg)
    target_words = targets[0] if targets else []
    direction = None
    for w in reversed(rest):
        if w in MOTIONS:
            direction = "backward" if w == "back" else w
            break
    obj = _phrase([w for w in obj_words if w not in MOTIONS or w in SIDES]) if obj_words else None
    target = _phrase(target_words) if target_words else None
    if verb in MOTION_VERBS and (obj is None or obj.empty or set(obj_words) <= MOTIONS | FILLER) and target is None and direction:
        return Parse("move", direction=direction)
    if verb in PUSH_VERBS:
        d = direction if direction in ("left", "right", "forward", "backward") else "forward"
        if obj is not None and obj.side == d and not (obj.colour or obj.shape):
            obj = None
        return Parse("push", obj=obj or Phrase(), direction=d)
    if verb in PICK_VERBS and verb != "lift" or (verb == "lift" and obj is not None and not obj.empty):
        return Parse("pick", obj=obj or Phrase())
    if verb in PLACE_VERBS | MOTION_VERBS:
        if target is None:
            return Parse("pick", obj=obj or Phrase())
        if obj is None or obj.empty or obj.pronoun:
            return Parse("place", target=target)
        return Parse("pick_place", obj=obj, target=target)
    if obj is not None and (obj.colour or obj.shape):  # a bare noun phrase: "the red cube"
        return Parse("pick", obj=obj)
    return Parse("default")


# ----------------------------------------------------------------------------- grounding
def closed_on_something(width: float) -> bool:
    """Whether a gripper opening (m) can have an object between the fingers: neither (nearly)
    open nor closed on nothing."""
    return 0.004 <= float(width) <= S.OPEN_WIDTH - 0.01


#: Distance (m) from the TCP within which the movable object is the one between the closed fingers.
HELD_RADIUS = 0.05


def held_object(state: torch.Tensor, objects: torch.Tensor) -> int | None:
    """Row of the movable object between the fingers (one env: state [8], objects [N, 12])."""
    if not closed_on_something(state[7]):
        return None
    movable = _movable(objects)
    d = (objects[:, :3] - state[:3]).norm(dim=-1)
    d = torch.where(movable, d, torch.full_like(d, float("inf")))
    i = int(d.argmin())
    return i if float(d[i]) < HELD_RADIUS else None


def _movable(objects: torch.Tensor) -> torch.Tensor:
    shape = objects[:, O.SHAPE].long()
    return torch.stack([shape == O.SHAPES.index(s) for s in O.MOVABLE_SHAPES]).any(0)


def ground(phrase: Phrase, state: torch.Tensor, objects: torch.Tensor, role: str, exclude: int | None = None) -> int:
    """Bind a phrase to an object row for one env; ``role`` is "object" or "target"."""
    n = objects.shape[0]
    movable = _movable(objects)
    if phrase.pronoun and role == "object":
        held = held_object(state, objects)
        if held is not None:
            return held
    cand = torch.ones(n, dtype=torch.bool)
    if exclude is not None:
        cand[exclude] = False
    if phrase.shape is not None:
        by_shape = cand & (objects[:, O.SHAPE].long() == O.SHAPES.index(phrase.shape))
        cand = by_shape if by_shape.any() else cand & movable
    else:  # unknown or missing noun: most salient of the right kind
        kind = movable if role == "object" else ~movable
        if not (cand & kind).any():
            kind = torch.ones(n, dtype=torch.bool)
        cand = cand & kind
    if phrase.colour is not None:
        by_colour = cand & (objects[:, O.COLOUR].long() == O.COLOUR_NAMES.index(phrase.colour))
        if by_colour.any():
            cand = by_colour
    idx = cand.nonzero().flatten()
    if phrase.side is not None and len(idx) > 1:
        y = objects[idx, 1]
        idx = idx[[int(y.argmin() if phrase.side == "left" else y.argmax())]]
    if phrase.size is not None and len(idx) > 1:
        size = objects[idx][:, O.HALF].prod(-1)
        idx = idx[[int(size.argmin() if phrase.size == "small" else size.argmax())]]
    d = (objects[idx, :2] - state[:2]).norm(dim=-1)
    return int(idx[int(d.argmin())])


def nearest_movable(state: torch.Tensor, objects: torch.Tensor) -> int:
    return ground(Phrase(), state, objects, "object")


def program(p: Parse, state: torch.Tensor, objects: torch.Tensor, confusions: bool = True) -> list[S.Skill]:
    """The skills a parse runs, for one env. ``confusions=False`` is exact grounding for the two-
    object rule (used to label demos); word-level grounding is the same either way."""
    held = held_object(state, objects)
    if p.mode == "move":
        return [S.Move(p.direction, 0.1)]
    if p.mode == "lift":
        return [S.Lift(0.1)]
    if p.mode == "move_down_grasp":
        return [S.MoveDownAndGrasp()]
    if p.mode in ("gripper_open", "gripper_close"):
        return [S.Gripper(close=p.mode == "gripper_close")]
    if p.mode == "push":
        return [S.Push(ground(p.obj, state, objects, "object"), p.direction, 0.1)]
    if p.mode == "default":
        return [S.Pick(nearest_movable(state, objects))]
    if p.mode == "pick":
        obj = ground(p.obj, state, objects, "object")
        if obj == held:
            return [S.Lift(0.05)]
        return [S.Pick(obj)]
    if p.mode == "place":
        target = ground(p.target, state, objects, "target", exclude=held)
        if held is None:
            return _empty_place(objects, target)
        return [S.PlaceOn(target, held=held)]
    # pick_place
    obj = ground(p.obj, state, objects, "object")
    target = ground(p.target, state, objects, "target", exclude=obj)
    if obj == held:
        return [S.PlaceOn(target, held=obj)]
    if confusions:
        d_obj = (objects[obj, :2] - state[:2]).norm()
        d_tgt = (objects[target, :2] - state[:2]).norm()
        if d_tgt < d_obj:
            return _empty_place(objects, target)
    return [S.Pick(obj), S.PlaceOn(target, held=obj)]


def _empty_place(objects: torch.Tensor, target: int) -> list[S.Skill]:
    o = objects[target]
    above = torch.stack([o[0], o[1], (o[2] + o[9] + 0.08).clamp(min=S.HOVER)])
    return [S.MoveTo(above, tol=0.02), S.Gripper(close=False)]
