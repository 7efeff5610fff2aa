"""Object rows for a task's objects from perceived frames, carried between frames with proprio.

The task declares its objects (:attr:`~sarl_torchrl.envs.tasks.base.SARLBenchEnv.OBJECTS`: name,
colour, shape, nominal size), as a user declares what a detector should look for; which row is
which object, and where each is, comes from the camera. :class:`ObjectTracker` keeps one row per
declared object (the order of ``("observation", "objects")``, so the Q-function's slots and the
VLA's tokens mean what they meant on the privileged rows):

- :meth:`ObjectTracker.update` (a perceived frame): each detection goes to the declared object of
  its colour and shape; among several alike (PlateAndBin's two white plates) the nearest to where
  that object was last seen, else the nearest in size, else left to right (image left is -y);
- an object not seen, seen with under 60% of the pixels of its fullest view, or seen at a size far
  from its declared one (a part of it: the arm in front), keeps its last row (occluded, it has not
  moved); one never seen yet
  gets its declared size and colour at the origin of the table, with ``seen`` false;
- :meth:`ObjectTracker.track` (a base step without a frame): the held object moves with the TCP
  (closed fingers centre it: under the TCP, at the height it was taken at, turned with the hand;
  frames do not move it while held, the hand hides part of it); an object is picked up when the fingers stop closing
  with something between them (their width in the grammar's "closed on something" band and
  unchanged for a step; a closing gripper passes every width) near it, and falls straight down onto
  what is under it when they open again. Nothing else moves without a new frame.
"""

from __future__ import annotations

import numpy as np
import torch

from ..envs.tasks import objects as O
from ..vla.grammar import HELD_RADIUS, closed_on_something
from .detect import Detection

#: Finger-gap change (m) per base step below which the fingers are still (blocked by what they hold).
STILL_WIDTH = 0.0005
#: Opening (m) beyond the grasp's width at which the fingers have let go.
RELEASE_GAP = 0.004
#: Share of an object's fullest view below which a detection is taken as an occluded view and not used.
VISIBLE = 0.6


def _yaw_of(q: np.ndarray) -> float:
    w, x, y, z = q
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def _quat_z(yaw: float) -> list[float]:
    return [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]


class ObjectTracker:
    """Rows ``[N, 12]`` of a task's declared objects (``specs``: :class:`~sarl_torchrl.envs.tasks.objects.ObjectSpec`)."""

    def __init__(self, specs):
        self.specs = tuple(specs)
        if not self.specs:
            raise ValueError("ObjectTracker needs the task's declared objects (OBJECTS)")
        self.reset()

    def reset(self) -> None:
        """A new episode: nothing seen, nothing held."""
        self.rows = np.zeros((len(self.specs), O.OBJECT_FEATURES))
        for i, s in enumerate(self.specs):
            self.rows[i, 3:7] = _quat_z(0.0)
            self.rows[i, O.HALF] = s.half_size
            self.rows[i, O.COLOUR] = s.colour_id
            self.rows[i, O.SHAPE] = s.shape_id
        self.seen = np.zeros(len(self.specs), bool)
        self.best_px = np.zeros(len(self.specs))  # pixels of each object's fullest view so far
        self.held: int | None = None
        self._width: float | None = None  # the gripper opening at the last step
        self._held_width = 0.0  # ... when it took what it holds
        self._dz = 0.0  # the held object's height under the TCP

    # ------------------------------------------------------------------ frames
    def update(self, dets: list[Detection], held: int | None, state) -> None:
        """A perceived frame: ``dets`` with the index of the held one (or None), proprio ``state`` ``[8]``."""
        state = _np(state)
        assigned = self.assign(dets)
        for slot, j in assigned.items():
            if slot == self.held:
                continue  # the hand hides part of what it holds: the grasp offset places it better
            d = dets[j]
            if d.pixels < VISIBLE * self.best_px[slot] or not self.plausible(slot, d):
                continue  # mostly hidden (the arm in front): its last good view places it better
            self.best_px[slot] = max(self.best_px[slot], d.pixels) if self.seen[slot] else d.pixels
            self.rows[slot, :3] = d.position
            self.rows[slot, 3:7] = _quat_z(d.yaw)
            self.rows[slot, O.HALF] = d.half
            self.seen[slot] = True
        slot_of = {j: s for s, j in assigned.items()}
        self._gripper(state, slot_of.get(held) if held is not None else None)

    def plausible(self, slot: int, d: Detection) -> bool:
        """A view whose size is far from the declared object's is a part of it (the rest hidden): not used."""
        want = sorted(self.specs[slot].half_size[:2])
        got = sorted(d.half[:2])
        lo, hi = (0.75, 1.3) if self.specs[slot].shape in ("plate", "bin") else (0.6, 1.6)
        return all(lo <= g / max(w, 1e-6) <= hi for g, w in zip(got, want))

    @property
    def needs_look(self) -> bool:
        """Whether a declared object has not been seen yet (a frame at the next VLA query, not the next decision)."""
        return not bool(self.seen.all())

    def assign(self, dets: list[Detection]) -> dict[int, int]:
        """Declared object (slot) -> detection index, by colour and shape (see the module docstring)."""
        from scipy.optimize import linear_sum_assignment

        out: dict[int, int] = {}
        kinds = {}
        for i, s in enumerate(self.specs):
            kinds.setdefault((s.colour, s.shape), []).append(i)
        for (colour, shape), slots in kinds.items():
            cand = [j for j, d in enumerate(dets) if d.colour == colour and d.shape == shape]
            if not cand:
                continue
            if len(slots) == 1 and len(cand) == 1:
                out[slots[0]] = cand[0]
                continue
            cost = np.zeros((len(slots), len(cand)))
            order = np.argsort([dets[j].xy[1] for j in cand]).argsort()  # left to right
            for a, slot in enumerate(slots):
                for b, j in enumerate(cand):
                    d = dets[j]
                    size = abs(d.half[0] - self.specs[slot].half_size[0])
                    if self.seen[slot]:
                        cost[a, b] = np.hypot(*(np.asarray(d.xy) - self.rows[slot, :2]))
                    else:
                        cost[a, b] = 10 * size + 1e-3 * abs(order[b] - a)
                    if len(cand) > len(slots):  # a second blob of one colour: prefer the one of the right size
                        cost[a, b] += 5 * size
            for a, b in zip(*linear_sum_assignment(cost)):
                out[slots[a]] = cand[b]
        return out

    # ------------------------------------------------------------------ between frames
    def track(self, state) -> None:
        """A base step without a frame: pick up, release, and move the held object with the TCP."""
        self._gripper(_np(state), None)

    def _gripper(self, state: np.ndarray, seen_held: int | None) -> None:
        """Fingers that stop closing on something take the movable object between them (the one a frame
        sees held, else the nearest tracked one); fingers that open again release it. A closing
        gripper passes every width on its way, so only a blocked one (width unchanged) holds."""
        w, prev = float(state[7]), self._width
        self._width = w
        if self.held is not None:
            if not closed_on_something(w) or w > self._held_width + RELEASE_GAP:
                self._release()
            else:
                self._move_held(state)
            return
        if prev is None or not closed_on_something(w) or abs(w - prev) > STILL_WIDTH:
            return
        slot = seen_held if seen_held is not None else self._nearest_movable(state)
        if slot is not None:
            self._grasp(slot, state)
            self._held_width = w

    def _move_held(self, state: np.ndarray) -> None:
        """Closed fingers centre what they hold: it sits under the TCP at the height it was taken at,
        turned with the hand."""
        self.rows[self.held, :3] = [state[0], state[1], state[2] + self._dz]
        self.rows[self.held, 3:7] = _quat_z(_yaw_of(state[3:7]))

    def _release(self) -> None:
        """Open fingers: what was held falls straight down onto what is under it (a receptacle's
        floor or top, a cube's top, else the table)."""
        if self.held is None:
            return
        i, self.held = self.held, None
        self.best_px[i] *= 0.5  # it is somewhere new, maybe partly hidden: a smaller view of it counts
        x, y = self.rows[i, :2]
        support = 0.0
        for j, s in enumerate(self.specs):
            if j == i or not self.seen[j]:
                continue
            r = self.rows[j]
            if abs(x - r[0]) > r[7] or abs(y - r[1]) > r[8]:
                continue
            top = O.BIN_WALL if s.shape == "bin" else r[2] + r[9]  # a bin's floor; a plate's or a cube's top
            if top < self.rows[i, 2]:
                support = max(support, top)
        self.rows[i, 2] = support + self.rows[i, 9]

    def _nearest_movable(self, state: np.ndarray) -> int | None:
        movable = [i for i, s in enumerate(self.specs) if s.shape in O.MOVABLE_SHAPES and self.seen[i]]
        near = [(np.linalg.norm(self.rows[i, :3] - state[:3]), i) for i in movable]
        near = [x for x in near if x[0] < HELD_RADIUS]
        return min(near)[1] if near else None

    def _grasp(self, slot: int, state: np.ndarray) -> None:
        self.held = slot
        self._dz = float(np.clip(self.rows[slot, 2] - state[2], -0.04, 0.02))  # what it holds, below or at the TCP

    def tensor(self) -> torch.Tensor:
        return torch.tensor(self.rows, dtype=torch.float32)


def _np(x) -> np.ndarray:
    return np.asarray(x.detach().cpu() if isinstance(x, torch.Tensor) else x, dtype=np.float64).reshape(-1)
