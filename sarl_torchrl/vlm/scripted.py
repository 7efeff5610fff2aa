"""SceneVLM: an offline stand-in for the paper's VLM, from the instruction text and the visible scene.

It proposes what a VLM asked "which short commands could a robot policy follow next?" tends to
answer, and nothing it could not know:

- **decompositions in the instruction's own words**, ungrounded: "move the hammer to the plate,
  then grasp the purple ball" gives "pick up the hammer", "place it on the plate", "grasp the
  purple ball"; the instruction itself is a candidate too;
- **attribute prompts** for what it sees: "pick up the gray bar", "place it on the white plate",
  "put it in the bin", "place it on the red cube";
- **spatial and size words** where the scene has several of a kind: "place it on the right
  plate", "place it on the largest plate", "pick up the left cube";
- **referents resolved from the image**: "the leftmost cube" is the cube furthest image-left,
  so "pick up the blue cube" is as plausible as the instruction's words (superlatives:
  leftmost, rightmost, largest, biggest, smallest; unknown nouns such as "the hammer" likewise);
- **primitives**: motions, "lift up", "move down and grasp", open/close the gripper, and
  "reset to home".

Each candidate gets a plausibility score from what the image shows and the words of the task:
prompts about objects the instruction names score higher, and "pick" prompts score higher with
an empty gripper, "place" prompts with something in it. Proposals and selections are drawn
without replacement with probability proportional to ``exp(score / noise)``, so ``noise``
sets how often a less plausible prompt is offered (``noise -> 0``: always the top ``n``).

What it reads: the object rows (colour id, shape id, position, size: what the image shows) and
proprio (what is between the fingers). It never reads success flags, stages or oracle plans.
"""

from __future__ import annotations

import math
import re

import numpy as np

from ..envs.tasks import objects as O
from ..vla import grammar as G
from .base import VLM, Scene, Turn

#: How a VLM names each shape (first: its usual word).
SHAPE_WORDS = {"cube": "cube", "ball": "ball", "bar": "bar", "plate": "plate", "bin": "bin"}
RECEPTACLES = ("plate", "bin")
PRIMITIVES = (
    "move left",
    "move right",
    "move forward",
    "move backward",
    "lift up",
    "move down and grasp",
    "open the gripper",
    "close the gripper",
)
RESET_HOME = "reset to home"
_VERBS = r"(?:pick up|put|move|place|stack|grasp|grab|take|bring|lift)"
_PREPS = r"(?:onto|on top of|on|into|in|to)"
_CLAUSE = re.compile(rf"^(?:(?P<verb>{_VERBS})\s+)?(?:both\s+)?(?:the\s+)?(?P<obj>.+?)(?:\s+{_PREPS}\s+(?:the\s+)?(?P<rec>.+))?$")


class SceneVLM(VLM):
    """Scripted candidate proposer (see the module docstring).

    Args:
        noise: sampling temperature over plausibility scores (0 = deterministic top-n).
        seed: seed of its own generator (it never touches global RNGs).
        primitives: offer motion/gripper primitives and "reset to home".
    """

    reads_objects = True

    def __init__(self, noise: float = 0.3, seed: int = 0, primitives: bool = True):
        super().__init__()
        if noise < 0:
            raise ValueError(f"noise must be >= 0, got {noise}")
        self.noise = float(noise)
        self.primitives = bool(primitives)
        self.rng = np.random.default_rng(seed)

    # ------------------------------------------------------------------ interface
    def _propose(self, image, instruction, n, scene):
        scores = self.vocabulary(instruction, self._perceive(image, scene))
        return self._draw(scores, n)

    def _select(self, image, instruction, cache, n, scene):
        scene = self._perceive(image, scene)
        known = self.vocabulary(instruction, scene)
        words = set(_words(instruction))
        scores = {p: known.get(p, _overlap_score(p, words, self._holding(scene))) for p in cache}
        return self._draw(scores, n)

    def _next_prompt(self, image, instruction, history, scene):
        """ICL-VLM: the most plausible command (sampled at ``noise``) in light of the history.

        From the earlier turns it reads what a VLM sees in the images: if the scene changed since
        the last command was first sent (the arm or an object moved), that command seems to be
        working and is kept with a bonus; if nothing moved, it seems stuck and is penalised, more
        the longer it has been repeated. It does not know what the VLA does with a command, only
        what the words and the scene suggest: the paper's "semantically meaningful, but lacks
        grounding".
        """
        scene = self._perceive(image, scene)
        scores = self.vocabulary(instruction, scene)
        if history:
            last = history[-1].prompt
            run = 0
            for turn in reversed(history):
                if turn.prompt != last:
                    break
                run += 1
            moved = self._moved(history[-run], image, scene) if last in scores else None
            if moved is not None:
                scores[last] += self.PERSIST if moved else -self.STUCK * run
        return self._draw(scores, 1)[0]

    PERSIST, STUCK = 0.5, 0.4

    def state_dict(self) -> dict:
        return {**super().state_dict(), "rng": self.rng.bit_generator.state}

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.rng.bit_generator.state = state["rng"]

    # ------------------------------------------------------------------ perception
    # What it sees, behind three hooks so that a VLM perceiving from pixels (ImageVLM) can reuse
    # the vocabulary and scoring below unchanged.
    def _perceive(self, image, scene: Scene | None) -> Scene:
        """The object rows it reasons over (here: the privileged ones it is given)."""
        return self._need(scene)

    def _held(self, scene: Scene) -> int | None:
        """Row of the object it sees in the gripper, if any."""
        return G.held_object(scene.state, scene.objects)

    def _holding(self, scene: Scene) -> bool:
        """Whether something is in the gripper, seen or not (picks vs places)."""
        return self._held(scene) is not None

    def _moved(self, first: "Turn", image, scene: Scene) -> bool | None:
        """Did the scene visibly change since ``first`` was sent (None: cannot tell)?"""
        return None if first.scene is None else _scene_moved(first.scene, scene)

    # ------------------------------------------------------------------ candidates
    @staticmethod
    def _need(scene: Scene | None) -> Scene:
        if scene is None:
            raise ValueError("SceneVLM perceives the scene from Scene(objects, state); pass scene=")
        return scene

    def vocabulary(self, instruction: str, scene: Scene | None) -> dict[str, float]:
        """Every prompt it could say in this scene, with its plausibility score."""
        scene = self._need(scene)
        objs = scene.objects
        held, holding = self._held(scene), self._holding(scene)
        words = set(_words(instruction))
        things = [_describe(objs, i) for i in range(objs.shape[0])]
        movable = [t for t in things if t["shape"] in O.MOVABLE_SHAPES]
        receptacles = [t for t in things if t["shape"] in RECEPTACLES]
        out: dict[str, float] = {}
        kinds: dict[str, str] = {}

        def add(prompt: str, score: float, kind: str):
            if kind == "pick":
                score += -0.6 if holding else 0.6
            elif kind == "place":
                score += 0.6 if holding else -0.6
            out[prompt] = max(out.get(prompt, -math.inf), score)
            kinds[prompt] = kind

        add(" ".join(instruction.split()), 0.3, "task")
        # Decompositions that reuse the instruction's words (ungrounded).
        for verb, obj, rec in _clauses(instruction):
            if obj:
                add(f"pick up the {obj}", 1.0, "pick")
                if verb in ("grasp", "grab", "take", "pick up"):
                    add(f"{verb} the {obj}", 0.9, "pick")
            if rec:
                add(_place(rec), 1.0, "place")
        # What it sees: attribute prompts, boosted when the instruction names the colour or shape
        # or calls it by a name the VLA may not know (e.g. the gray bar is "the hammer").
        alias = _ground_unknown_nouns(instruction, things)
        for i, nouns in _ground_superlatives(instruction, things).items():
            alias.setdefault(i, set()).update(nouns)
        for i, t in enumerate(things):
            t["alias"] = alias.get(i, set())
        for t in movable:
            add(f"pick up the {t['colour']} {t['noun']}", 0.4 + _mention(t, words) + (0.6 if t["alias"] else 0.0), "pick")
        for t in receptacles:
            add(_place(f"{t['colour']} {t['noun']}"), 0.4 + _mention(t, words), "place")
        for t in movable:
            if t["shape"] == "cube":
                add(f"place it on the {t['colour']} cube", 0.1 + _mention(t, words) + (0.4 if "stack" in words else 0.0), "place")
        # Spatial and size words where there are several of a kind.
        for kind_list, role in ((receptacles, "place"), (movable, "pick")):
            by_noun: dict[str, list[dict]] = {}
            for t in kind_list:
                by_noun.setdefault(t["noun"], []).append(t)
            for noun, group in by_noun.items():
                if len(group) < 2:
                    continue
                base = 0.3 + (0.4 if noun in words else 0.0)
                bonus = lambda w: 0.4 if w in words else 0.0  # noqa: E731
                for side in ("left", "right"):
                    phrase = f"{side} {noun}" if role == "place" else f"{side} {noun}"
                    text = _place(phrase) if role == "place" else f"pick up the {phrase}"
                    add(text, base + bonus(side) + bonus(side + "most"), role)
                if role == "place":
                    sizes = [t["size"] for t in group]
                    if max(sizes) > 1.2 * min(sizes):
                        add(_place(f"largest {noun}"), base + bonus("largest") + bonus("large"), role)
                        add(_place(f"smallest {noun}"), base + bonus("smallest") + bonus("small"), role)
                        # Its paraphrases: which one a VLA follows is for RL to find out (FlowVLA
                        # places on the medium plate for "large" 22% of the time, for "big" 8%).
                        add(_place(f"large {noun}"), base + 0.5 * bonus("largest"), role)
                        add(_place(f"big {noun}"), base + 0.5 * bonus("largest"), role)
        if self.primitives:
            for p in PRIMITIVES:
                add(p, -0.2, "primitive")
            add(RESET_HOME, 0.0, "primitive")
        self._reason(out, kinds, instruction, objs, things, held)
        return out

    @staticmethod
    def _reason(
        out: dict[str, float], kinds: dict[str, str], instruction: str, objs, things: list[dict], held: int | None
    ) -> None:
        """What a VLM infers from the instruction and the image together.

        Holding an object the instruction gives a destination ("the red cube ... on the plate
        on the right"): prompts naming that destination are more plausible. An object that
        already lies on or in a receptacle of the kind the instruction sends it to looks done:
        picking it up again is less plausible.
        """
        clauses = [(set(_words(o)), set(_words(r)) - _STOP) for _, o, r in _clauses(instruction) if o and r]
        if held is not None:
            for obj_words, rec_words in clauses:
                if _names(things[held], obj_words):
                    for p, kind in kinds.items():
                        if kind == "place":
                            target = set(_words(p.split(" the ", 1)[-1])) - _STOP
                            out[p] += 0.7 * len(target & rec_words) / max(len(target), 1)
        done = []
        for i, t in enumerate(things):
            if t["shape"] not in O.MOVABLE_SHAPES or i == held:
                continue
            j = _resting_on(objs, i)
            if j is None:
                continue
            for obj_words, rec_words in clauses:
                if _names(t, obj_words) and things[j]["noun"] in rec_words:
                    done.append(t)
        for p, kind in kinds.items():
            if kind == "pick" and any({t["colour"], t["noun"]} <= set(_words(p)) for t in done):
                out[p] -= 0.8

    def _draw(self, scores: dict[str, float], n: int) -> list[str]:
        prompts = list(scores)
        s = np.array([scores[p] for p in prompts], dtype=np.float64)
        if self.noise > 0:
            keys = s / self.noise + self.rng.gumbel(size=len(s))  # Gumbel-top-n = sampling without replacement
        else:
            keys = s + 1e-9 * -np.arange(len(s))
        order = np.argsort(-keys, kind="stable")
        return [prompts[i] for i in order[:n]]


# ------------------------------------------------------------------------- helpers
def _words(text: str) -> list[str]:
    return re.findall(r"[a-z]+", text.lower())


def _describe(objects, i: int) -> dict:
    shape = O.SHAPES[int(objects[i, O.SHAPE])]
    colour = O.COLOUR_NAMES[int(objects[i, O.COLOUR])]
    half = objects[i, O.HALF]
    return {
        "shape": shape,
        "noun": SHAPE_WORDS[shape],
        "colour": colour,
        "size": float(half[0] * half[1]),
        "y": float(objects[i, 1]),
    }


_STOP = {"the", "it", "on", "in", "to", "onto", "into", "of", "top", "place", "put", "a"}


#: Nouns of things a VLM would recognise as long and thin (SARL-Bench shows them as bars).
ELONGATED_NOUNS = {"hammer", "stick", "rod", "tool", "spatula", "knife", "spoon", "screwdriver", "wrench", "pen", "marker", "bat"}
KNOWN_NOUNS = {
    "cube",
    "cubes",
    "block",
    "blocks",
    "ball",
    "balls",
    "sphere",
    "bar",
    "bars",
    "plate",
    "plates",
    "dish",
    "bin",
    "basket",
    "container",
    "box",
    "gripper",
}


def _ground_unknown_nouns(instruction: str, things: list[dict]) -> dict[int, set[str]]:
    """Open-vocabulary grounding a VLM does from the image: an instruction noun that is no shape
    name ("the hammer") goes to the one visible movable object the instruction names no other
    way and whose look fits (long and thin for tool-like nouns). Returns {row: {noun}}."""
    words = _words(instruction)
    named = {i for i, t in enumerate(things) if t["colour"] in words or t["noun"] in words or t["noun"] + "s" in words}
    out: dict[int, set[str]] = {}
    for _, obj, _ in _clauses(instruction):
        if not obj:
            continue
        head = _words(obj)[-1]
        if head in KNOWN_NOUNS or head in O.COLOURS:
            continue
        pool = [i for i, t in enumerate(things) if t["shape"] in O.MOVABLE_SHAPES and i not in named]
        if head in ELONGATED_NOUNS:
            pool = [i for i in pool if things[i]["shape"] == "bar"]
        if len(pool) == 1:
            out.setdefault(pool[0], set()).add(head)
    return out


#: Spatial and size superlatives a VLM resolves from the image: word -> (attribute, pick the max?).
SUPERLATIVES = {
    "leftmost": ("y", False),
    "rightmost": ("y", True),
    "largest": ("size", True),
    "biggest": ("size", True),
    "smallest": ("size", False),
}


def _ground_superlatives(instruction: str, things: list[dict]) -> dict[int, set[str]]:
    """What a VLM looking at the image makes of "the leftmost cube": that cube, the one furthest
    image-left (-y) among the visible cubes, so its attribute prompt ("pick up the blue cube")
    is as plausible as the instruction's own words. Movable objects only (the receptacles of a
    kind may all look alike: "the white plate" would not single out the largest). Returns
    {row: {superlative}}."""
    out: dict[int, set[str]] = {}
    for _, obj, _ in _clauses(instruction):
        words = _words(obj or "")
        sup = [w for w in words if w in SUPERLATIVES]
        if not sup or not words:
            continue
        head = words[-1].rstrip("s")
        group = [
            i for i, t in enumerate(things) if t["shape"] in O.MOVABLE_SHAPES and (t["noun"] == head or head not in KNOWN_NOUNS)
        ]
        if len(group) < 2:
            continue
        attr, largest = SUPERLATIVES[sup[0]]
        pick = (max if largest else min)(group, key=lambda i: things[i][attr])
        out.setdefault(pick, set()).add(sup[0])
    return out


def _names(t: dict, phrase_words: set[str]) -> bool:
    """Does an instruction phrase ("red cube", "leftmost cube", "hammer") name this object?"""
    if phrase_words & t.get("alias", set()):
        return True
    colours = phrase_words & set(O.COLOUR_NAMES)
    if colours:
        return t["colour"] in colours
    return t["noun"] in phrase_words or t["noun"] + "s" in phrase_words


def _resting_on(objects, i: int) -> int | None:
    """Receptacle row that object ``i`` visibly lies on or in (footprint overlap, low height)."""
    p = objects[i, :3]
    for j in range(objects.shape[0]):
        if O.SHAPES[int(objects[j, O.SHAPE])] not in RECEPTACLES:
            continue
        q, half = objects[j, :3], objects[j, O.HALF]
        if abs(float(p[0] - q[0])) < float(half[0]) and abs(float(p[1] - q[1])) < float(half[1]) and float(p[2]) < 0.08:
            return j
    return None


def _scene_moved(before: Scene, now: Scene, tol: float = 0.01) -> bool:
    """Did the arm or any object visibly move (more than ``tol`` m) between two views?"""
    tcp = float((now.state[:3] - before.state[:3]).norm())
    objs = float((now.objects[:, :3] - before.objects[:, :3]).norm(dim=-1).max()) if now.objects.shape[0] else 0.0
    return max(tcp, objs) > tol


def _mention(t: dict, words: set[str]) -> float:
    return 0.4 * (t["colour"] in words) + 0.2 * (t["noun"] in words or t["noun"] + "s" in words)


def _place(receptacle: str) -> str:
    return (
        f"put it in the {receptacle}" if receptacle.split()[-1] in ("bin", "basket", "box") else f"place it on the {receptacle}"
    )


def _clauses(instruction: str) -> list[tuple[str | None, str | None, str | None]]:
    """(verb, object phrase, receptacle phrase) per clause; verbless clauses reuse the last verb."""
    text = instruction.lower().strip().rstrip(".")
    parts = [p.strip() for p in re.split(r",\s*then\s+|,\s*and\s+|\s+then\s+|,\s*|\s+and\s+(?=the\s)", text) if p.strip()]
    out, verb = [], None
    for part in parts:
        m = _CLAUSE.match(part)
        if not m:
            continue
        verb = m.group("verb") or verb
        obj, rec = m.group("obj"), m.group("rec")
        obj = obj.strip() if obj else None
        # A colour list ("the red, green and blue cubes") or a bare colour is no object phrase.
        if obj and (len(obj.split()) > 4 or {"and", "at", "on", "in"} & set(obj.split()) or obj.split()[-1] in O.COLOURS):
            obj = None
        out.append((verb, obj, rec.strip() if rec else None))
    return out


def _overlap_score(prompt: str, words: set[str], held: bool) -> float:
    """Plausibility of a cached prompt it did not generate itself (e.g. a demo's)."""
    w = _words(prompt)
    score = 0.2 + 0.5 * len(set(w) & words) / max(len(set(w)), 1)
    if {"pick", "grasp", "grab"} & set(w):
        score += -0.6 if held else 0.6
    if {"place", "put", "drop"} & set(w):
        score += 0.6 if held else -0.6
    return score
