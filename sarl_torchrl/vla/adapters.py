"""Between a served VLA's conventions and ours: what it is sent (``ObservationMap``) and how its
actions become our controller's (``ActionAdapter``).

Our side: proprio ``[8]`` = TCP position (3), TCP quaternion wxyz (4), gripper width (1);
images uint8 ``[3, H, W]`` per camera; ManiSkill's ``pd_ee_delta_pose`` controller takes
``[dx, dy, dz, rx, ry, rz, g]`` normalised to [-1, 1]: position in units of 0.1 m, rotation an
XYZ-Euler delta in units of 0.1 rad (clipped by norm), gripper +1 open / -1 closed.

A served policy has its own: LIBERO-trained π0/π0.5 read ``observation/image`` and
``observation/wrist_image`` (224×224×3 uint8, HWC) and an 8-d state (EEF position, axis-angle,
two finger joints), and answer ``[H, 7]`` deltas (position and axis-angle in robosuite OSC
units: 1 = 0.05 m and 0.5 rad) with gripper +1 closed. DROID policies read two cameras,
7 joint positions and a gripper position, and answer joint velocities plus a gripper position
in [0, 1] (1 closed), so they need ``pd_joint_vel``. The presets below write these down; a
user with another convention builds an ``ObservationMap`` / ``ActionAdapter`` from the config
(``vla.observation`` / ``vla.action``). The LIBERO and DROID presets follow those policies'
published conventions; no π0 checkpoint could be run here, so their numbers (units, signs) are
checked against hand computations, not against a LIBERO-trained policy acting in ManiSkill.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F
from mani_skill.utils.geometry.rotation_conversions import axis_angle_to_matrix, matrix_to_euler_angles, quaternion_to_axis_angle

#: What a state layout may list (each maps our proprio to that many numbers).
STATE_FIELDS = {
    "proprio": 8,  # ours, unchanged
    "eef_pos": 3,
    "eef_quat_wxyz": 4,
    "eef_axis_angle": 3,
    "gripper_width": 1,
    "gripper_qpos": 2,  # the two finger joints (LIBERO): +w/2, -w/2
    "gripper_closed": 1,  # 0 open .. 1 closed (DROID's gripper position)
    "joint_position": 7,  # the arm's joint angles (needs the env's joint positions)
    "qpos": None,  # every joint position, as the env reports them (Panda: 9); for project VLAs behind serve-vla
}
OPEN_WIDTH = 0.08  # Panda's fully open finger gap (m)


def resize_with_pad(img: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """uint8 ``[B, 3, h, w]`` -> ``[B, 3, height, width]``: scaled to fit, keeping the aspect
    ratio, and padded with black (openpi's convention, so square policies see undistorted scenes)."""
    b, c, h, w = img.shape
    if (h, w) == (height, width):
        return img
    scale = min(height / h, width / w)
    nh, nw = max(1, round(h * scale)), max(1, round(w * scale))
    small = F.interpolate(img.float(), size=(nh, nw), mode="bilinear", align_corners=False, antialias=True)
    out = torch.zeros(b, c, height, width)
    top, left = (height - nh) // 2, (width - nw) // 2
    out[:, :, top : top + nh, left : left + nw] = small
    return out.round().clamp(0, 255).to(torch.uint8)


@dataclass
class ObservationMap:
    """Which of our observations go to which key of an openpi request, in which layout.

    Args:
        images: wire key -> camera name (``{"observation/image": "global"}``).
        image_size: ``[H, W]`` every image is resized-with-pad to; ``None``: as rendered.
        image_layout: ``"hwc"`` (openpi's) or ``"chw"``.
        state: wire key -> the :data:`STATE_FIELDS` concatenated there (``{}``: no state).
        objects_key: where our object rows go (``None``: not sent; project VLAs read them).
        prompt_key: where the prompt goes.
        extra: constant entries added to every request (e.g. a robot-type tag).
    """

    images: dict[str, str] = field(default_factory=dict)
    image_size: list[int] | None = None
    image_layout: str = "hwc"
    state: dict[str, list[str]] = field(default_factory=lambda: {"observation/state": ["proprio"]})
    objects_key: str | None = None
    prompt_key: str = "prompt"
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        bad = [f for fields in self.state.values() for f in fields if f not in STATE_FIELDS]
        if bad:
            raise ValueError(f"unknown state field(s) {bad}; known: {', '.join(STATE_FIELDS)}")
        if self.image_layout not in ("hwc", "chw"):
            raise ValueError(f"image_layout must be 'hwc' or 'chw', got {self.image_layout!r}")
        if self.image_size is not None and (len(self.image_size) != 2 or min(self.image_size) < 1):
            raise ValueError(f"image_size must be [H, W], got {self.image_size}")

    @property
    def cameras(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(self.images.values()))

    @property
    def reads_joints(self) -> bool:
        return any(f in ("joint_position", "qpos") for fields in self.state.values() for f in fields)

    def state_vector(self, fields: list[str], proprio: torch.Tensor, qpos: torch.Tensor | None = None) -> np.ndarray:
        """Our proprio ``[8]`` (and the robot's joint positions, for ``joint_position``) as ``fields`` (float32)."""
        p = proprio.float().cpu()
        pos, quat, width = p[:3], p[3:7], p[7:8]
        parts = {
            "proprio": p,
            "eef_pos": pos,
            "eef_quat_wxyz": quat,
            "eef_axis_angle": quaternion_to_axis_angle(quat),
            "gripper_width": width,
            "gripper_qpos": torch.cat([width / 2, -width / 2]),
            "gripper_closed": (1 - width / OPEN_WIDTH).clamp(0, 1),
        }
        if "joint_position" in fields or "qpos" in fields:
            if qpos is None:
                raise KeyError("the observation map sends joint positions, but none were read from the env")
            parts["joint_position"] = qpos.float().cpu()[:7]
            parts["qpos"] = qpos.float().cpu()
        return torch.cat([parts[f] for f in fields]).numpy().astype(np.float32)

    def requests(
        self,
        state: torch.Tensor,
        objects: torch.Tensor | None,
        prompts: list[str],
        images: dict[str, torch.Tensor] | None = None,
        qpos: torch.Tensor | None = None,
    ) -> list[dict]:
        """One :meth:`request` per env of a flat batch (the openpi protocol has no batch dimension)."""
        return [
            self.request(
                state[i],
                None if objects is None else objects[i],
                prompts[i],
                None if images is None else {c: f[i] for c, f in images.items()},
                None if qpos is None else qpos[i],
            )
            for i in range(state.shape[0])
        ]

    def request(
        self,
        proprio: torch.Tensor,
        objects: torch.Tensor | None,
        prompt: str,
        images: dict[str, torch.Tensor] | None = None,
        qpos: torch.Tensor | None = None,
    ) -> dict:
        """One env's request (``proprio [8]``, ``objects [N, 12]``, ``images`` camera -> ``[3, H, W]``,
        ``qpos`` the robot's joint positions)."""
        msg = dict(self.extra)
        for key, cam in self.images.items():
            if images is None or cam not in images:
                raise KeyError(f"the observation map sends camera {cam!r} at {key!r}, but it was not rendered")
            img = images[cam][None].cpu()
            if self.image_size is not None:
                img = resize_with_pad(img, *self.image_size)
            img = img[0]
            msg[key] = (img.permute(1, 2, 0) if self.image_layout == "hwc" else img).contiguous().numpy().astype(np.uint8)
        for key, fields in self.state.items():
            msg[key] = self.state_vector(fields, proprio, qpos)
        if self.objects_key is not None:
            if objects is None:
                raise KeyError(f"the observation map sends object rows at {self.objects_key!r}, but the task has none")
            msg[self.objects_key] = objects.float().cpu().numpy()
        msg[self.prompt_key] = prompt
        return msg


@dataclass
class ActionAdapter:
    """A served policy's action chunk ``[H, D]`` -> our controller's ``[T, action_dim]``.

    Args:
        mode: ``"ee_delta"`` (position + rotation deltas + gripper, for ``pd_ee_delta_pose``)
            or ``"joint"`` (joint values + gripper passed through, e.g. ``pd_joint_vel``).
        pos_unit / rot_unit: metres / radians one unit of the policy's action means.
        rotation: the policy's rotation delta, ``"axis_angle"`` or ``"euler_xyz"``.
        gripper: ``"open_positive"`` (ours: +1 open), ``"close_positive"`` (LIBERO: +1 closed)
            or ``"closed_unit"`` (DROID: 0 open .. 1 closed).
        pos_dims / rot_dims / gripper_dim: where those live in the policy's action vector
            (``"joint"`` mode: ``pos_dims`` lists the joint dims).
        chunk: execute only the first ``chunk`` actions of each answer (``None``: all).
    """

    mode: str = "ee_delta"
    pos_unit: float = 0.1
    rot_unit: float = 0.1
    rotation: str = "euler_xyz"
    gripper: str = "open_positive"
    pos_dims: list[int] = field(default_factory=lambda: [0, 1, 2])
    rot_dims: list[int] = field(default_factory=lambda: [3, 4, 5])
    gripper_dim: int = 6
    chunk: int | None = None
    #: our controller's units (ManiSkill Panda pd_ee_delta_pose: ±0.1 m, ±0.1 rad)
    controller_pos_unit: float = 0.1
    controller_rot_unit: float = 0.1

    def __post_init__(self):
        if self.mode not in ("ee_delta", "joint"):
            raise ValueError(f"mode must be 'ee_delta' or 'joint', got {self.mode!r}")
        if self.rotation not in ("axis_angle", "euler_xyz"):
            raise ValueError(f"rotation must be 'axis_angle' or 'euler_xyz', got {self.rotation!r}")
        if self.gripper not in ("open_positive", "close_positive", "closed_unit"):
            raise ValueError(f"gripper must be open_positive, close_positive or closed_unit, got {self.gripper!r}")
        if self.chunk is not None and int(self.chunk) < 1:
            raise ValueError(f"chunk must be >= 1 or null, got {self.chunk}")

    @property
    def is_identity(self) -> bool:
        return self == ActionAdapter(chunk=self.chunk)

    def action_dim(self) -> int:
        return len(self.pos_dims) + (0 if self.mode == "joint" else len(self.rot_dims)) + 1

    def gripper_ours(self, g: torch.Tensor) -> torch.Tensor:
        if self.gripper == "close_positive":
            return -g
        if self.gripper == "closed_unit":
            return 1 - 2 * g
        return g

    def __call__(self, actions: np.ndarray | torch.Tensor) -> torch.Tensor:
        a = torch.as_tensor(np.asarray(actions), dtype=torch.float32)
        if a.ndim != 2:
            raise ValueError(f"a policy answer's actions must be [H, D], got shape {tuple(a.shape)}")
        if self.is_identity:  # our own conventions (a project VLA behind serve-vla): any action size, unchanged
            return (a if self.chunk is None else a[: int(self.chunk)]).clone()
        need = max([*self.pos_dims, *([] if self.mode == "joint" else self.rot_dims), self.gripper_dim]) + 1
        if a.shape[-1] < need:
            raise ValueError(f"the policy answered {a.shape[-1]}-d actions; the action adapter reads dims up to {need - 1}")
        if self.chunk is not None:
            a = a[: int(self.chunk)]
        g = self.gripper_ours(a[:, self.gripper_dim : self.gripper_dim + 1]).clamp(-1, 1)
        if self.mode == "joint":
            return torch.cat([a[:, self.pos_dims], g], -1)
        pos = a[:, self.pos_dims] * (self.pos_unit / self.controller_pos_unit)
        rot = a[:, self.rot_dims] * self.rot_unit  # radians
        if self.rotation == "axis_angle":
            rot = matrix_to_euler_angles(axis_angle_to_matrix(rot), "XYZ")
        rot = rot / self.controller_rot_unit
        # Clipped by norm, as ManiSkill's controller clips it: a per-component clamp (what the VLA
        # transform's action bounds would do) would turn a large rotation's axis.
        norm = rot.norm(dim=-1, keepdim=True)
        rot = torch.where(norm > 1, rot / norm.clamp_min(1e-12), rot)
        return torch.cat([pos.clamp(-1, 1), rot, g], -1)


#: Ready-made conventions (``vla.preset``): ``sarl`` is ours (project VLAs served by ``sarl serve-vla``).
PRESETS: dict[str, dict] = {
    "sarl": {
        "observation": dict(
            images={},
            image_size=None,
            state={"observation/state": ["proprio"]},
            objects_key="observation/objects",
            prompt_key="prompt",
        ),
        "action": dict(),
    },
    "libero": {
        "observation": dict(
            images={"observation/image": "global", "observation/wrist_image": "hand"},
            image_size=[224, 224],
            image_layout="hwc",
            state={"observation/state": ["eef_pos", "eef_axis_angle", "gripper_qpos"]},
            objects_key=None,
            prompt_key="prompt",
        ),
        "action": dict(mode="ee_delta", pos_unit=0.05, rot_unit=0.5, rotation="axis_angle", gripper="close_positive"),
    },
    "lerobot": {  # a LeRobot policy served by sarl_torchrl.vla.lerobot_policy (LIBERO-style data by default)
        "observation": dict(
            images={"observation.images.image": "global", "observation.images.wrist_image": "hand"},
            image_size=[256, 256],
            image_layout="hwc",
            state={"observation.state": ["eef_pos", "eef_axis_angle", "gripper_qpos"]},
            objects_key=None,
            prompt_key="task",
        ),
        "action": dict(mode="ee_delta", pos_unit=0.05, rot_unit=0.5, rotation="axis_angle", gripper="close_positive"),
    },
    "droid": {
        "observation": dict(
            images={"observation/exterior_image_1_left": "global", "observation/wrist_image_left": "hand"},
            image_size=[224, 224],
            image_layout="hwc",
            state={"observation/joint_position": ["joint_position"], "observation/gripper_position": ["gripper_closed"]},
            objects_key=None,
            prompt_key="prompt",
        ),
        "action": dict(mode="joint", pos_dims=[0, 1, 2, 3, 4, 5, 6], gripper_dim=7, gripper="closed_unit"),
    },
}


def from_preset(preset: str, observation: dict | None = None, action: dict | None = None):
    """``(ObservationMap, ActionAdapter)`` of a preset, with the given fields overriding it."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; presets: {', '.join(PRESETS)}")
    # Deep copies: a client may adjust its map (the cameras a served VLA announces); the presets stay as written.
    obs = copy.deepcopy({**PRESETS[preset]["observation"], **{k: v for k, v in (observation or {}).items() if v is not None}})
    act = copy.deepcopy({**PRESETS[preset]["action"], **{k: v for k, v in (action or {}).items() if v is not None}})
    names = {f.name for f in dataclasses.fields(ObservationMap)}
    unknown = sorted(set(obs) - names) + sorted(set(act) - {f.name for f in dataclasses.fields(ActionAdapter)})
    if unknown:
        raise ValueError(f"unknown observation/action mapping key(s): {unknown}")
    return ObservationMap(**obs), ActionAdapter(**act)
