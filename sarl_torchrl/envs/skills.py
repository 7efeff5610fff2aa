"""Scripted closed-loop skill controllers on privileged, object-centric state.

They are the demo generator for the VLA and the oracle that proves each SARL-Bench task is
solvable. Every skill is a small state machine over a *batch* of envs: ``start(state, objects,
mask)`` (re)starts it for the masked envs, ``step(state, objects)`` returns the 7-d
``pd_ee_delta_pose`` action ``[B, 7]`` and a ``done`` flag ``[B]``; ``succeeded`` says whether a
skill that can check itself (``Pick``) got what it wanted. Inputs are exactly the env
observation: ``state`` ``[B, 8]`` (TCP position, TCP quaternion wxyz, gripper width) and
``objects`` ``[B, N, 12]`` (rows as in :mod:`sarl_torchrl.envs.tasks.objects`). Objects are
named by their row index (an int, or a ``[B]`` tensor when the referent differs per env).

Control: each phase of a skill gives a target TCP position, a target yaw (gripper pointing down)
and a gripper command; a proportional controller turns the pose error into a clipped delta-pose
action, re-reading object poses every step (closed loop). ``pd_ee_delta_pose`` deltas are
relative to the current pose and the arm covers ~40% of a commanded delta per step, hence a gain
of 2. Rotations: measured on ManiSkill 3.0.1's Panda, a rotation command c turns the TCP by -c
about world-aligned axes, so the controller sends minus the world-frame rotation error.

Directions (``Move``, ``Push``) are in the "global" camera's terms: left = -y, right = +y,
forward = +x (away from the robot, toward the camera), backward = -x, up = +z, down = -z.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import torch
from mani_skill.utils.geometry.rotation_conversions import (
    quaternion_invert,
    quaternion_multiply,
    quaternion_to_axis_angle,
    quaternion_to_matrix,
)

from .tasks import objects as O

#: TCP pose of the Panda's rest configuration (no joint noise): position and yaw.
HOME_POS = (0.0, 0.0, 0.17)
HOME_YAW = 0.0
GRIP_OPEN, GRIP_CLOSE = 1.0, -1.0
#: Fully open gripper width (m).
OPEN_WIDTH = 0.08
#: Lowest TCP height for grasps (fingertips just above the table).
MIN_GRASP_Z = 0.012
HOVER = 0.1

DIRECTIONS: dict[str, tuple[float, float, float]] = {
    "left": (0.0, -1.0, 0.0),
    "right": (0.0, 1.0, 0.0),
    "forward": (1.0, 0.0, 0.0),
    "backward": (-1.0, 0.0, 0.0),
    "up": (0.0, 0.0, 1.0),
    "down": (0.0, 0.0, -1.0),
}


# ----------------------------------------------------------------------------- geometry
def down_quat(yaw: torch.Tensor) -> torch.Tensor:
    """Quaternion (wxyz) of a gripper pointing down with its x-axis at ``yaw``: Rz(yaw) Rx(pi)."""
    return torch.stack([torch.zeros_like(yaw), torch.cos(yaw / 2), torch.sin(yaw / 2), torch.zeros_like(yaw)], -1)


def tcp_yaw(quat: torch.Tensor) -> torch.Tensor:
    R = quaternion_to_matrix(quat)
    return torch.atan2(R[..., 1, 0], R[..., 0, 0])


def object_yaw(quat: torch.Tensor) -> torch.Tensor:
    w, x, y, z = quat.unbind(-1)
    return torch.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def wrap(a: torch.Tensor) -> torch.Tensor:
    return (a + math.pi) % (2 * math.pi) - math.pi


def grasp_yaw(obj: torch.Tensor) -> torch.Tensor:
    """Gripper yaw that closes the fingers (TCP y-axis) across the object, nearest the home yaw.

    Cubes are symmetric every 90 degrees, bars every 180 (fingers across the short side), balls
    in any direction.
    """
    yaw = object_yaw(obj[..., O.QUAT])
    shape = obj[..., O.SHAPE].long()
    period = torch.where(shape == O.SHAPES.index("bar"), math.pi, math.pi / 2)
    period = torch.where(shape == O.SHAPES.index("ball"), 2 * math.pi, period)
    rel = yaw - HOME_YAW
    best = rel - period * torch.round(rel / period)
    best = torch.where(shape == O.SHAPES.index("ball"), torch.zeros_like(best), best)
    return HOME_YAW + best


def top_z(obj: torch.Tensor) -> torch.Tensor:
    return obj[..., 2] + obj[..., O.HALF][..., 2]


def support_z(obj: torch.Tensor) -> torch.Tensor:
    """Height an object placed *on/into* ``obj`` rests at (its bottom)."""
    is_bin = obj[..., O.SHAPE].long() == O.SHAPES.index("bin")
    floor = obj[..., 2] - obj[..., O.HALF][..., 2] + O.BIN_WALL
    return torch.where(is_bin, floor, top_z(obj))


def pose_action(
    state: torch.Tensor,
    pos: torch.Tensor,
    yaw: torch.Tensor,
    grip: torch.Tensor,
    kp: float = 2.0,
    kr: float = 1.5,
    max_step: float = 1.0,
) -> torch.Tensor:
    """Clipped proportional delta-pose action toward (pos, yaw-down), with gripper command."""
    dpos = (pos - state[:, :3]) / 0.1 * kp
    dpos = dpos * (max_step / dpos.norm(dim=-1, keepdim=True).clamp_min(max_step))
    q_cur = state[:, 3:7]
    q_err = quaternion_multiply(down_quat(yaw), quaternion_invert(q_cur))
    q_err = torch.where(q_err[:, :1] < 0, -q_err, q_err)
    drot = (-quaternion_to_axis_angle(q_err) / 0.1 * kr).clamp(-1, 1)
    return torch.cat([dpos, drot, grip[:, None]], -1)


def _index(obj, batch: int, device) -> torch.Tensor:
    if isinstance(obj, torch.Tensor):
        return obj.to(device=device, dtype=torch.long).expand(batch)
    return torch.full((batch,), int(obj), dtype=torch.long, device=device)


def select(objects: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    return objects[torch.arange(objects.shape[0], device=objects.device), idx]


# ----------------------------------------------------------------------------- engine
@dataclass
class Cmd:
    """What one phase asks for: TCP target, yaw, gripper; whether the phase is over; optional jump."""

    pos: torch.Tensor
    yaw: torch.Tensor
    grip: torch.Tensor
    reached: torch.Tensor
    jump: torch.Tensor | None = None  # [B] long, -1 = no jump; else phase to go to when reached


Phase = Callable[[torch.Tensor, torch.Tensor, "Skill"], Cmd]


class Skill:
    """A batched phase machine. Subclasses define ``phases`` and, if needed, ``_on_start``."""

    #: Steps after which a phase is abandoned and the next one starts (closed-loop safety).
    phase_timeout: int = 40
    #: Steps after which the whole skill gives up.
    max_steps: int = 200
    phases: Sequence[Phase] = ()

    def __init__(self):
        self.phase: torch.Tensor | None = None

    def start(self, state: torch.Tensor, objects: torch.Tensor, mask: torch.Tensor | None = None) -> None:
        b, dev = state.shape[0], state.device
        if self.phase is None or self.phase.shape[0] != b:
            self.phase = torch.zeros(b, dtype=torch.long, device=dev)
            self.t_phase = torch.zeros(b, dtype=torch.long, device=dev)
            self.t = torch.zeros(b, dtype=torch.long, device=dev)
            self.succeeded = torch.zeros(b, dtype=torch.bool, device=dev)
            self.start_pos = state[:, :3].clone()
            self.start_yaw = tcp_yaw(state[:, 3:7])
            self.entry_pos = state[:, :3].clone()
            self.entry_yaw = tcp_yaw(state[:, 3:7])
            self.last_grip = torch.full((b,), GRIP_OPEN, device=dev)
            mask = torch.ones(b, dtype=torch.bool, device=dev)
        mask = torch.ones(b, dtype=torch.bool, device=dev) if mask is None else mask.to(dev)
        self.phase[mask] = 0
        self.t_phase[mask] = 0
        self.t[mask] = 0
        self.succeeded[mask] = False
        self.start_pos[mask] = state[mask, :3]
        self.start_yaw[mask] = tcp_yaw(state[mask, 3:7])
        self.entry_pos[mask] = state[mask, :3]
        self.entry_yaw[mask] = tcp_yaw(state[mask, 3:7])
        self.last_grip[mask] = torch.where(state[mask, 7] > OPEN_WIDTH - 0.01, GRIP_OPEN, GRIP_CLOSE)
        self._on_start(state, objects, mask)

    def _on_start(self, state, objects, mask) -> None:
        pass

    @property
    def done(self) -> torch.Tensor:
        return self.phase >= len(self.phases)

    def step(self, state: torch.Tensor, objects: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self.phase is None:
            raise RuntimeError(f"{type(self).__name__}.step called before start")
        b = state.shape[0]
        n = len(self.phases)
        cmds = [ph(state, objects, self) for ph in self.phases]
        ar = torch.arange(b, device=state.device)
        idx = self.phase.clamp(max=n - 1)
        pos = torch.stack([c.pos for c in cmds])[idx, ar]
        yaw = torch.stack([c.yaw for c in cmds])[idx, ar]
        grip = torch.stack([c.grip for c in cmds])[idx, ar]
        reached = torch.stack([c.reached for c in cmds])[idx, ar]
        jumps = torch.stack(
            [c.jump if c.jump is not None else torch.full((b,), -1, device=state.device, dtype=torch.long) for c in cmds]
        )[idx, ar]
        done = self.done
        # Finished envs hold still with the last gripper command.
        pos = torch.where(done[:, None], state[:, :3], pos)
        yaw = torch.where(done, tcp_yaw(state[:, 3:7]), yaw)
        grip = torch.where(done, self.last_grip, grip)
        action = pose_action(state, pos, yaw, grip)
        action[done, :6] = 0
        self.last_grip = grip
        # Advance.
        active = ~done
        self.t += active.long()
        self.t_phase += active.long()
        advance = active & (reached | (self.t_phase >= self.phase_timeout))
        nxt = torch.where(jumps >= 0, jumps, self.phase + 1)
        self.phase = torch.where(advance, nxt, self.phase)
        # Phases that hold or move relative to "where this phase began" read entry_pos/yaw.
        self.entry_pos = torch.where(advance[:, None], state[:, :3], self.entry_pos)
        self.entry_yaw = torch.where(advance, tcp_yaw(state[:, 3:7]), self.entry_yaw)
        self.t_phase = torch.where(advance, torch.zeros_like(self.t_phase), self.t_phase)
        self.phase = torch.where(active & (self.t >= self.max_steps), torch.full_like(self.phase, n), self.phase)
        return action, self.done


def _near(state, pos, tol):
    return (state[:, :3] - pos).norm(dim=-1) < tol


def _yaw_ok(state, yaw, tol=0.08):
    return wrap(tcp_yaw(state[:, 3:7]) - yaw).abs() < tol


def _const(b, value, device):
    return torch.full((b,), float(value), device=device)


def _wait(steps: int, grip: float):
    """Hold position with a gripper command for ``steps`` steps."""

    def phase(state, objects, sk):
        b, dev = state.shape[0], state.device
        return Cmd(sk.entry_pos, sk.entry_yaw, _const(b, grip, dev), sk.t_phase >= steps - 1)

    return phase


# ----------------------------------------------------------------------------- skills
class Gripper(Skill):
    """Open or close the gripper in place."""

    max_steps = 20

    def __init__(self, close: bool):
        super().__init__()
        g = GRIP_CLOSE if close else GRIP_OPEN
        self.phases = (_wait(8, g),)


class MoveTo(Skill):
    """Move the TCP to an absolute position (and yaw), keeping the gripper as it is (or as given)."""

    max_steps = 80

    def __init__(
        self, pos: Sequence[float] | torch.Tensor, yaw: float | None = None, grip: float | None = None, tol: float = 0.01
    ):
        super().__init__()
        self.target = torch.as_tensor(pos, dtype=torch.float32)
        self.yaw, self.grip, self.tol = yaw, grip, tol
        self.phases = (self._go,)

    def _go(self, state, objects, sk):
        b, dev = state.shape[0], state.device
        pos = self.target.to(dev).expand(b, 3)
        yaw = sk.start_yaw if self.yaw is None else _const(b, self.yaw, dev)
        grip = sk.last_grip if self.grip is None else _const(b, self.grip, dev)
        return Cmd(pos, yaw, grip, _near(state, pos, self.tol) & _yaw_ok(state, yaw))


class Move(Skill):
    """Move the TCP by ``distance`` metres in a named direction from where the skill started."""

    max_steps = 60

    def __init__(self, direction: str, distance: float = 0.1, tol: float = 0.01):
        super().__init__()
        if direction not in DIRECTIONS:
            raise ValueError(f"unknown direction {direction!r}; known: {tuple(DIRECTIONS)}")
        self.offset = torch.tensor(DIRECTIONS[direction]) * float(distance)
        self.tol = tol
        self.phases = (self._go,)

    def _go(self, state, objects, sk):
        pos = sk.start_pos + self.offset.to(state.device)
        pos = torch.cat([pos[:, :2], pos[:, 2:].clamp(min=MIN_GRASP_Z)], -1)
        return Cmd(pos, sk.start_yaw, sk.last_grip, _near(state, pos, self.tol))


class Lift(Move):
    """Lift the TCP (and whatever it holds) straight up."""

    def __init__(self, height: float = 0.1):
        super().__init__("up", height)


class ResetHome(Skill):
    """Drive the TCP back to the rest pose (position and yaw, gripper pointing down).

    First rises to a safe height at the current xy so nothing on the table is swept, then goes
    home and opens the gripper (the rest configuration is open). A proportional pose controller
    in end-effector space: the arm has no joint-space command under ``pd_ee_delta_pose``.
    """

    max_steps = 80

    def __init__(self, open_gripper: bool = True):
        super().__init__()
        self.phases = (self._rise, self._home, _wait(8, GRIP_OPEN) if open_gripper else self._noop)

    def _rise(self, state, objects, sk):
        b, dev = state.shape[0], state.device
        z = max(HOME_POS[2], 0.12)
        pos = torch.cat([state[:, :2], torch.full((b, 1), z, device=dev)], -1)
        reached = state[:, 2] >= z - 0.02
        return Cmd(pos, tcp_yaw(state[:, 3:7]), sk.last_grip, reached)

    def _home(self, state, objects, sk):
        b, dev = state.shape[0], state.device
        pos = torch.tensor(HOME_POS, device=dev).expand(b, 3)
        yaw = _const(b, HOME_YAW, dev)
        reached = _near(state, pos, 0.01) & _yaw_ok(state, yaw, 0.05)
        return Cmd(pos, yaw, sk.last_grip, reached)

    def _noop(self, state, objects, sk):
        return Cmd(
            state[:, :3], tcp_yaw(state[:, 3:7]), sk.last_grip, torch.ones(state.shape[0], dtype=torch.bool, device=state.device)
        )


class Pick(Skill):
    """Grasp an object from above and lift it; re-tries (up to ``retries``) when the grasp slips.

    Phases: rise to hover height, move above the object (aligning the fingers across it), open,
    descend to its centre, close, lift, then verify the object rose with the gripper.
    """

    max_steps = 220

    def __init__(self, obj, lift: float = 0.12, retries: int = 2):
        super().__init__()
        self.obj, self.lift, self.retries = obj, lift, retries
        self.phases = (self._rise, self._above, self._descend, _wait(7, GRIP_CLOSE), self._lift, self._verify)

    def _on_start(self, state, objects, mask):
        b = state.shape[0]
        self.idx = _index(self.obj, b, state.device)
        if not hasattr(self, "tries") or self.tries.shape[0] != b:
            self.tries = torch.zeros(b, dtype=torch.long, device=state.device)
        self.tries[mask] = 0

    def _target(self, objects):
        return select(objects, self.idx)

    def _rise(self, state, objects, sk):
        o = self._target(objects)
        z = (top_z(objects).amax(1) + 0.06).clamp(min=HOVER)
        z = torch.maximum(z, state[:, 2])
        pos = torch.cat([state[:, :2], z[:, None]], -1)
        reached = state[:, 2] >= torch.minimum(z, top_z(objects).amax(1) + 0.05) - 0.01
        return Cmd(pos, grasp_yaw(o), sk.last_grip, reached)

    def _above(self, state, objects, sk):
        o = self._target(objects)
        z = (top_z(objects).amax(1) + 0.05).clamp(min=HOVER)
        pos = torch.cat([o[:, :2], z[:, None]], -1)
        yaw = grasp_yaw(o)
        reached = _near(state, pos, 0.015) & _yaw_ok(state, yaw) & (state[:, 7] > OPEN_WIDTH - 0.01)
        grip = torch.full_like(yaw, GRIP_OPEN)
        return Cmd(pos, yaw, grip, reached)

    def _descend(self, state, objects, sk):
        o = self._target(objects)
        z = o[:, 2].clamp(min=MIN_GRASP_Z)
        pos = torch.cat([o[:, :2], z[:, None]], -1)
        reached = _near(state, pos, 0.006)
        return Cmd(pos, grasp_yaw(o), torch.full_like(z, GRIP_OPEN), reached)

    def _lift(self, state, objects, sk):
        pos = sk.entry_pos + torch.tensor([0.0, 0.0, self.lift], device=state.device)
        return Cmd(pos, sk.entry_yaw, torch.full_like(pos[:, 0], GRIP_CLOSE), _near(state, pos, 0.015))

    def _verify(self, state, objects, sk):
        o = self._target(objects)
        rest = o[:, O.HALF][:, 2]
        holding = (o[:, 2] > rest + 0.5 * self.lift) & (state[:, 7] > 0.004) & ((o[:, :3] - state[:, :3]).norm(dim=-1) < 0.05)
        sk.succeeded = sk.succeeded | holding
        retry = ~holding & (self.tries < self.retries)
        self.tries = self.tries + retry.long()
        jump = torch.where(retry, torch.zeros_like(self.idx), torch.full_like(self.idx, -1))
        grip = torch.where(retry, torch.full_like(rest, GRIP_OPEN), torch.full_like(rest, GRIP_CLOSE))
        return Cmd(state[:, :3], tcp_yaw(state[:, 3:7]), grip, torch.ones_like(holding), jump)


#: Spots in a bin, in units of its inner half-width, in the order they are filled: two opposite
#: corners first, then the other two, then the centre (see ``PlaceOn._free_spot_in_bin``).
BIN_SPOTS = ((-0.45, -0.45), (0.45, 0.45), (0.45, -0.45), (-0.45, 0.45), (0.0, 0.0))
#: A spot is clear when nothing inside lies within this of it (4 cm cubes and balls).
BIN_SPOT_CLEARANCE = 0.045


class PlaceOn(Skill):
    """Carry the held object over a target (plate, cube, bin) and set it down there, then back off.

    The descent servoes the *held object's* position (closed loop), so a grasp that is off-centre
    still lands the object on the target. In a bin the object is released just below the rim, on
    the first clear spot of ``BIN_SPOTS``.
    """

    max_steps = 200

    def __init__(self, target, held, clearance: float = 0.006, retreat: float = 0.08):
        super().__init__()
        self.target, self.held, self.clearance, self.retreat = target, held, clearance, retreat
        self.phases = (self._rise, self._above, self._descend, _wait(6, GRIP_OPEN), self._back_off)

    def _on_start(self, state, objects, mask):
        b = state.shape[0]
        self.t_idx = _index(self.target, b, state.device)
        self.h_idx = _index(self.held, b, state.device)

    def _carry_z(self, objects, held):
        """TCP height at which the held object's bottom clears every other object by 5 cm."""
        others = torch.ones(objects.shape[:2], dtype=torch.bool, device=objects.device)
        others[torch.arange(objects.shape[0], device=objects.device), self.h_idx] = False
        tops = torch.where(others, top_z(objects), torch.zeros_like(others, dtype=objects.dtype))
        return tops.amax(1) + 0.05 + 2 * held[:, O.HALF][:, 2]

    def _rise(self, state, objects, sk):
        held = select(objects, self.h_idx)
        z = torch.maximum(self._carry_z(objects, held), state[:, 2])
        pos = torch.cat([state[:, :2], z[:, None]], -1)
        return Cmd(
            pos, tcp_yaw(state[:, 3:7]), torch.full_like(z, GRIP_CLOSE), state[:, 2] >= self._carry_z(objects, held) - 0.015
        )

    def _goal_obj_pos(self, objects):
        tgt, held = select(objects, self.t_idx), select(objects, self.h_idx)
        is_bin = tgt[:, O.SHAPE].long() == O.SHAPES.index("bin")
        z = support_z(tgt) + held[:, O.HALF][:, 2] + self.clearance
        z = torch.where(is_bin, torch.maximum(z, top_z(tgt) - held[:, O.HALF][:, 2]), z)
        xy = torch.where(is_bin[:, None], self._free_spot_in_bin(objects, tgt), tgt[:, :2])
        return torch.cat([xy, z[:, None]], -1)

    def _free_spot_in_bin(self, objects, tgt):
        """The first clear spot of :data:`BIN_SPOTS`, in their fixed order, so that a second
        object is not dropped onto the first; none clear: the farthest from what is inside.

        Why a fixed order starting at a corner: "the spot farthest from what is inside" with
        the first object at the centre flipped between corners with a centimetre of its
        position, and FlowVLA at noise 0 averaged the corners back onto the first cube. With the
        first object in corner A the second goes to the opposite corner, 9.6 cm away, for any
        position near A."""
        b, dev = objects.shape[0], objects.device
        inner = (tgt[:, O.HALF][:, 0] - O.BIN_WALL)[:, None]
        spots = tgt[:, None, :2] + torch.tensor(BIN_SPOTS, dtype=objects.dtype, device=dev)[None] * inner[..., None]
        inside = ((objects[..., :2] - tgt[:, None, :2]).abs() <= inner[..., None]).all(-1)
        inside &= objects[..., O.SHAPE].long() != O.SHAPES.index("bin")
        inside[torch.arange(b, device=dev), self.h_idx] = False
        d = (spots[:, :, None] - objects[:, None, :, :2]).norm(dim=-1)  # [B, spots, N]
        d = torch.where(inside[:, None], d, torch.full_like(d, 1.0)).amin(-1)
        clear = d >= BIN_SPOT_CLEARANCE
        order = torch.arange(len(BIN_SPOTS), 0, -1, device=dev, dtype=objects.dtype)  # earlier spots first
        pick = torch.where(clear.any(-1), (clear * order).argmax(-1), d.argmax(-1))
        return spots[torch.arange(b, device=dev), pick]

    def _above(self, state, objects, sk):
        goal = self._goal_obj_pos(objects)
        held = select(objects, self.h_idx)
        offset = state[:, :3] - held[:, :3]
        pos = goal + offset
        pos = torch.cat([pos[:, :2], self._carry_z(objects, held)[:, None]], -1)
        dxy = (held[:, :2] - goal[:, :2]).norm(dim=-1)
        return Cmd(pos, tcp_yaw(state[:, 3:7]), torch.full_like(dxy, GRIP_CLOSE), dxy < 0.01)

    def _descend(self, state, objects, sk):
        goal = self._goal_obj_pos(objects)
        held = select(objects, self.h_idx)
        pos = state[:, :3] + (goal - held[:, :3])
        err = (held[:, :3] - goal).norm(dim=-1)
        reached = err < 0.006
        return Cmd(pos, tcp_yaw(state[:, 3:7]), torch.full_like(err, GRIP_CLOSE), reached)

    def _back_off(self, state, objects, sk):
        pos = sk.entry_pos + torch.tensor([0.0, 0.0, self.retreat], device=state.device)
        return Cmd(pos, sk.entry_yaw, torch.full_like(pos[:, 0], GRIP_OPEN), _near(state, pos, 0.015))


class MoveDownAndGrasp(Skill):
    """Descend at the current xy onto whatever is below (an object's centre, or the table), close."""

    max_steps = 80

    def __init__(self):
        super().__init__()
        self.phases = (self._open, self._descend, _wait(7, GRIP_CLOSE))

    def _open(self, state, objects, sk):
        return Cmd(state[:, :3], sk.start_yaw, torch.full_like(state[:, 0], GRIP_OPEN), state[:, 7] > OPEN_WIDTH - 0.01)

    def _descend(self, state, objects, sk):
        movable = torch.zeros_like(objects[..., 0], dtype=torch.bool)
        for s in O.MOVABLE_SHAPES:
            movable |= objects[..., O.SHAPE].long() == O.SHAPES.index(s)
        dxy = (objects[..., :2] - state[:, None, :2]).norm(dim=-1)
        below = movable & (dxy < 0.03) & (objects[..., 2] < state[:, None, 2])
        z_obj = torch.where(below, objects[..., 2], torch.full_like(dxy, -1.0)).amax(1)
        z = torch.maximum(z_obj, torch.full_like(z_obj, MIN_GRASP_Z))
        pos = torch.cat([sk.start_pos[:, :2], z[:, None]], -1)
        reached = _near(state, pos, 0.006)
        return Cmd(pos, sk.start_yaw, torch.full_like(z, GRIP_OPEN), reached)


class Push(Skill):
    """Push an object ``distance`` metres in a horizontal direction with the closed gripper."""

    max_steps = 160

    def __init__(self, obj, direction: str, distance: float = 0.1):
        super().__init__()
        if direction not in ("left", "right", "forward", "backward"):
            raise ValueError(f"push direction must be horizontal, got {direction!r}")
        self.obj, self.distance = obj, float(distance)
        self.dir = torch.tensor(DIRECTIONS[direction][:2])
        self.phases = (self._rise, self._behind, self._lower, self._push, self._retreat)

    @property
    def pushed(self) -> torch.Tensor:
        """``[B]``: the push itself is over (what is left is the retreat)."""
        return self.phase >= self.phases.index(self._retreat)

    def _on_start(self, state, objects, mask):
        b = state.shape[0]
        self.idx = _index(self.obj, b, state.device)
        o = select(objects, self.idx)
        if not hasattr(self, "goal") or self.goal.shape[0] != b:
            self.goal = o[:, :2].clone()
        self.goal[mask] = o[mask, :2] + self.dir.to(state.device) * self.distance

    def _standoff(self, o):
        return o[:, :2] - self.dir.to(o.device) * (o[:, O.HALF][:, :2].norm(dim=-1, keepdim=True) + 0.03)

    def _rise(self, state, objects, sk):
        z = torch.maximum(top_z(objects).amax(1) + 0.05, state[:, 2])
        pos = torch.cat([state[:, :2], z[:, None]], -1)
        return Cmd(pos, sk.start_yaw, torch.full_like(z, GRIP_CLOSE), state[:, 2] >= top_z(objects).amax(1) + 0.04)

    def _behind(self, state, objects, sk):
        o = select(objects, self.idx)
        z = top_z(objects).amax(1) + 0.05
        pos = torch.cat([self._standoff(o), z[:, None]], -1)
        return Cmd(pos, _const(state.shape[0], HOME_YAW, state.device), torch.full_like(z, GRIP_CLOSE), _near(state, pos, 0.01))

    def _lower(self, state, objects, sk):
        o = select(objects, self.idx)
        z = o[:, 2].clamp(min=MIN_GRASP_Z + 0.005)
        pos = torch.cat([self._standoff(o), z[:, None]], -1)
        return Cmd(pos, _const(state.shape[0], HOME_YAW, state.device), torch.full_like(z, GRIP_CLOSE), _near(state, pos, 0.008))

    def _push(self, state, objects, sk):
        o = select(objects, self.idx)
        d = self.dir.to(o.device)
        # Creep forward by at most 2 cm per step so the object stops where it should.
        remaining = ((self.goal - o[:, :2]) * d).sum(-1)
        xy = state[:, :2] + d * remaining.clamp(0, 0.02)[:, None]
        pos = torch.cat([xy, state[:, 2:3]], -1)
        return Cmd(pos, _const(state.shape[0], HOME_YAW, state.device), torch.full_like(remaining, GRIP_CLOSE), remaining < 0.005)

    def _retreat(self, state, objects, sk):
        pos = sk.entry_pos + torch.tensor([0.0, 0.0, 0.06], device=state.device)
        return Cmd(pos, sk.entry_yaw, torch.full_like(pos[:, 0], GRIP_CLOSE), _near(state, pos, 0.015))
