"""Object rows for a task's objects from perceived frames, carried between frames with proprio.

The task declares its objects (:attr:`~sarl_torchrl.envs.tasks.base.SARLBenchEnv.OBJECTS`: name,
colour, shape, nominal size), as a user declares what a detector should look for; which row is
which object, and where each is, comes from the camera. :class:`ObjectTracker` keeps one row per
declared object (the order of ``("observation", "objects")``, so the Q-function's slots and the
VLA's tokens mean what they meant on the privileged rows):

- :meth:`ObjectTracker.update` (a perceived frame): each detection goes to the declared object of
  its colour and shape; among several alike (PlateAndBin's two white plates) the nearest to where
  that object was last seen, else the nearest in size, else left to right (image left is -y);
- an object not seen, or seen with under 60% of the pixels of its fullest view (the arm in front of
  it), keeps its last row (occluded, it has not moved); one never seen yet
  gets its declared size and colour at the origin of the table, with ``seen`` false;
- :meth:`ObjectTracker.track` (a base step without a frame): the held object moves with the TCP
  (its offset from the TCP when it was taken, and the TCP's yaw change since; frames do not move it
  while held, the hand hides part of it); an object is picked up when the fingers close on
  something near it (the grammar's held test on the tracked rows) and falls straight down onto what
  is under it when released. Nothing else moves without a new frame.
"""

from __future__ import annotations

import numpy as np
import torch

from ..envs.tasks import objects as O
from ..vla.grammar import closed_on_something
from .detect import HELD_RADIUS, Detection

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
        self._grip: tuple[np.ndarray, float, np.ndarray, float] | None = None  # TCP pos/yaw, object pos/yaw at grasp

    # ------------------------------------------------------------------ frames
    def update(self, dets: list[Detection], held: int | None, state) -> None:
        """A perceived frame: ``dets`` with the index of the held one (or None), proprio ``state`` ``[8]``."""
        state = _np(state)
        assigned = self.assign(dets)
        for slot, j in assigned.items():
            if slot == self.held and closed_on_something(state[7]):
                continue  # the hand hides part of what it holds: the grasp offset places it better
            d = dets[j]
            if d.pixels < VISIBLE * self.best_px[slot]:
                continue  # mostly hidden (the arm in front): its last good view places it better
            self.best_px[slot] = max(self.best_px[slot], d.pixels) if self.seen[slot] else d.pixels
            self.rows[slot, :3] = d.position
            self.rows[slot, 3:7] = _quat_z(d.yaw)
            self.rows[slot, O.HALF] = d.half
            self.seen[slot] = True
        slot_of = {j: s for s, j in assigned.items()}
        if held is not None and held in slot_of and slot_of[held] != self.held:
            self._grasp(slot_of[held], state)
        elif not closed_on_something(state[7]):
            self._release()
        elif self.held is None:
            self._pick(state)  # closed on something not seen: the nearest tracked movable object
        else:
            self.track(state)  # still held: where the hand took it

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
        """A base step without a frame: move the held object with the TCP; pick up or release."""
        state = _np(state)
        if not closed_on_something(state[7]):
            self._release()
            return
        if self.held is None:
            self._pick(state)
            return
        tcp0, tyaw0, pos0, yaw0 = self._grip
        dyaw = _yaw_of(state[3:7]) - tyaw0
        c, s = np.cos(dyaw), np.sin(dyaw)
        off = pos0 - tcp0
        off = np.array([c * off[0] - s * off[1], s * off[0] + c * off[1], off[2]])
        self.rows[self.held, :3] = state[:3] + off
        self.rows[self.held, 3:7] = _quat_z(yaw0 + dyaw)

    def _release(self) -> None:
        """Open fingers: what was held falls straight down onto what is under it (a receptacle's
        floor or top, a cube's top, else the table)."""
        if self.held is None:
            return
        i, self.held, self._grip = self.held, None, None
        self.best_px[i] = 0.0  # it is somewhere new: its next view is its best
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

    def _pick(self, state: np.ndarray) -> None:
        movable = [i for i, s in enumerate(self.specs) if s.shape in O.MOVABLE_SHAPES and self.seen[i]]
        near = [(np.linalg.norm(self.rows[i, :3] - state[:3]), i) for i in movable]
        near = [x for x in near if x[0] < HELD_RADIUS]
        if near:
            self._grasp(min(near)[1], state)

    def _grasp(self, slot: int, state: np.ndarray) -> None:
        self.held = slot
        self._grip = (state[:3].copy(), _yaw_of(state[3:7]), self.rows[slot, :3].copy(), _yaw_of(self.rows[slot, 3:7]))

    def tensor(self) -> torch.Tensor:
        return torch.tensor(self.rows, dtype=torch.float32)


def _np(x) -> np.ndarray:
    return np.asarray(x.detach().cpu() if isinstance(x, torch.Tensor) else x, dtype=np.float64).reshape(-1)
