"""SARLBenchEnv: what every SARL-Bench task shares.

A SARL-Bench task is a ManiSkill3 tabletop scene (Panda arm, ``pd_ee_delta_pose``) made of named
primitives (see :mod:`.objects`), a language instruction, a randomized layout, and an
``evaluate()`` that returns ``success`` plus one boolean flag per stage. Subclasses declare
``OBJECTS``, ``INSTRUCTION`` and ``STAGES``, optionally per-object layout regions, and implement
``_evaluate_stages``. The reward is sparse success by default; ``reward_mode="dense"`` gives the
stage-progress reward (number of stage flags that hold, plus one on success) and
``"normalized_dense"`` divides it by ``len(STAGES) + 1``.

Frame conventions: the table top is z = 0 and the robot base stands at x = -0.615 facing +x.
The scene camera "global" stands across the table facing the robot, and "left"/"right" in
instructions are as seen in its image (as a VLM looking at that image would use them): image left
is -y (the robot's right), image right is +y.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import sapien
import torch

from mani_skill.agents.robots import Panda
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import sapien_utils
from mani_skill.utils.scene_builder.table import TableSceneBuilder
from mani_skill.utils.structs.pose import Pose

from . import objects as O

#: Where objects are laid out by default: ((x_min, y_min), (x_max, y_max)) on the table.
DEFAULT_REGION = ((-0.17, -0.25), (0.15, 0.25))
#: Gap kept between object footprints when sampling a layout (metres).
LAYOUT_GAP = 0.02
#: Pose of the "global" scene camera (and of the video camera, at a higher resolution).
GLOBAL_CAMERA_POSE = sapien_utils.look_at(eye=[0.45, 0.0, 0.7], target=[-0.05, 0.0, 0.0])
#: "Static" (SARL-Bench v2): over the last STATIC_WINDOW control steps (0.25 s at 20 Hz) the object
#: moved less than STATIC_DISPLACEMENT metres and turned less than STATIC_ROTATION radians. v1 read
#: the solver's reported velocity instead, and the CPU solver reports 3-4 cm/s for a cube resting
#: on a cube that moves 0.3 mm in 65 steps (docs/results/sarl_ceiling/): standing towers failed.
STATIC_WINDOW = 5
STATIC_DISPLACEMENT = 2e-3
STATIC_ROTATION = 0.05


def yaw_to_quat(yaw: torch.Tensor) -> torch.Tensor:
    """Quaternions (w, x, y, z) of rotations by ``yaw`` about +z."""
    half = yaw / 2
    zeros = torch.zeros_like(half)
    return torch.stack([torch.cos(half), zeros, zeros, torch.sin(half)], dim=-1)


class SARLBenchEnv(BaseEnv):
    """Base class of the SARL-Bench tasks (not registered itself)."""

    SUPPORTED_ROBOTS = ["panda"]
    SUPPORTED_REWARD_MODES = ("sparse", "dense", "normalized_dense", "none")
    agent: Panda

    #: The objects of the scene, in the row order of ``("observation", "objects")``.
    OBJECTS: ClassVar[tuple[O.ObjectSpec, ...]] = ()
    #: The task's language instruction.
    INSTRUCTION: ClassVar[str] = ""
    #: Base steps per SARL decision (the semantic MDP's step); None: the user sets outer_policy.high_level_step.
    HIGH_LEVEL_STEP: ClassVar[int | None] = None
    #: Names of the stage flags ``evaluate()`` returns beside ``success``, in task order.
    STAGES: ClassVar[tuple[str, ...]] = ()
    #: Optional per-object layout regions (object name -> ((x0, y0), (x1, y1))).
    REGIONS: ClassVar[dict[str, tuple[tuple[float, float], tuple[float, float]]]] = {}
    #: Movable objects get a random yaw; receptacles keep yaw 0 unless listed here.
    RANDOM_YAW_RECEPTACLES: ClassVar[bool] = False

    def __init__(self, *args, robot_uids="panda", robot_init_qpos_noise=0.02, camera_size=64, hand_camera_size: int | None = None,
                 **kwargs):
        if not self.OBJECTS or not self.INSTRUCTION:
            raise TypeError(f"{type(self).__name__} must declare OBJECTS and INSTRUCTION")
        self.robot_init_qpos_noise = robot_init_qpos_noise
        self.camera_size = int(camera_size)
        # An optional wrist camera "hand" (on the Panda hand, looking along the fingers), for VLAs
        # trained with one (LIBERO's wrist_image, DROID's wrist_image_left). Off by default: a
        # camera the run never reads would only cost scene-building time.
        self.hand_camera_size = None if hand_camera_size is None else int(hand_camera_size)
        self.object_names = tuple(o.name for o in self.OBJECTS)
        if len(set(self.object_names)) != len(self.object_names):
            raise ValueError(f"duplicate object names in {self.object_names}")
        kwargs.setdefault("control_mode", "pd_ee_delta_pose")
        super().__init__(*args, robot_uids=robot_uids, **kwargs)

    # ------------------------------------------------------------------ scene
    @property
    def language_instruction(self) -> str:
        return self.INSTRUCTION

    @property
    def _default_sensor_configs(self):
        # Scene camera across the table, facing the robot: image left is -y.
        cams = [CameraConfig("global", GLOBAL_CAMERA_POSE, self.camera_size, self.camera_size, np.deg2rad(60), 0.01, 10)]
        if self.hand_camera_size:
            # Mounted on the hand link 6 cm to the side of the fingers (hand +x), 2 cm down, looking at
            # the fingertips (9 cm further along the hand's +z): the view a wrist camera gives.
            pose = sapien.Pose(p=[0.06, 0.0, 0.02], q=[0.4718579, 0.0, -0.8816746, 0.0])
            cams.append(CameraConfig("hand", pose, self.hand_camera_size, self.hand_camera_size, np.deg2rad(80), 0.01, 10,
                                     mount=self.agent.robot.links_map["panda_hand"]))
        return cams

    @property
    def _default_human_render_camera_configs(self):
        return CameraConfig("render_camera", GLOBAL_CAMERA_POSE, 384, 384, np.deg2rad(60), 0.01, 10)

    def _load_agent(self, options: dict):
        super()._load_agent(options, sapien.Pose(p=[-0.615, 0, 0]))

    def _load_scene(self, options: dict):
        self.table_scene = TableSceneBuilder(env=self, robot_init_qpos_noise=self.robot_init_qpos_noise)
        self.table_scene.build()
        self.actors = {spec.name: O.build_object(self.scene, spec) for spec in self.OBJECTS}
        self.specs = {spec.name: spec for spec in self.OBJECTS}
        rows = []
        for spec in self.OBJECTS:
            rows.append([*spec.half_size, spec.colour_id, spec.shape_id])
        self._static_features = torch.tensor(rows, dtype=torch.float32, device=self.device)
        # Object poses after each of the last STATIC_WINDOW control steps and now, per env: [B, n, W+1, 7].
        self._pose_history = torch.zeros(self.num_envs, len(self.OBJECTS), STATIC_WINDOW + 1, 7, device=self.device)

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        with torch.device(self.device):
            b = len(env_idx)
            self.table_scene.initialize(env_idx)
            xy = self._sample_layout(env_idx)
            for i, spec in enumerate(self.OBJECTS):
                p = torch.zeros(b, 3)
                p[:, :2] = xy[:, i]
                p[:, 2] = spec.rest_z
                if spec.movable or self.RANDOM_YAW_RECEPTACLES:
                    yaw = (self._uniform(env_idx) * 2 - 1) * np.pi
                else:
                    yaw = torch.zeros(b)
                self.actors[spec.name].set_pose(Pose.create_from_pq(p=p, q=yaw_to_quat(yaw)))
            self._after_layout(env_idx)
        self._pose_history[env_idx] = self._object_poses()[env_idx, :, None].expand(-1, -1, STATIC_WINDOW + 1, -1)

    def _step_action(self, action):
        action = super()._step_action(action)
        # After the (GPU) fetch, so the history holds the poses evaluate() sees.
        self._pose_history = torch.cat([self._pose_history[:, :, 1:], self._object_poses()[:, :, None]], dim=2)
        return action

    def _object_poses(self) -> torch.Tensor:
        return torch.stack([self.actors[n].pose.raw_pose for n in self.object_names], dim=1)

    def _after_layout(self, env_idx: torch.Tensor) -> None:
        """Hook for tasks whose referents depend on the layout (e.g. "the leftmost cube")."""

    def _uniform(self, env_idx: torch.Tensor, *shape: int) -> torch.Tensor:
        """U[0, 1) draws ``[len(env_idx), *shape]`` from ManiSkill's per-env episode RNG.

        Not the global torch RNG: episodes must depend only on the env's seed, never on what
        other code (rendering, policies) drew from torch in between.
        """
        idx = env_idx.cpu().numpy()
        draws = self._batched_episode_rng[idx].random_sample(shape) if shape else self._batched_episode_rng[idx].random_sample()
        return torch.as_tensor(np.asarray(draws), dtype=torch.float32).reshape(len(idx), *shape)

    def _sample_layout(self, env_idx: torch.Tensor, tries: int = 64, attempts: int = 50) -> torch.Tensor:
        """Collision-free xy positions ``[b, n_objects, 2]``.

        Objects are placed largest first, each by rejection sampling in its region; an env whose
        layout cannot be completed is redrawn whole (up to ``attempts`` times).
        """
        b, n = len(env_idx), len(self.OBJECTS)
        out = torch.zeros(b, n, 2)
        radii = torch.tensor([s.footprint for s in self.OBJECTS])
        order = sorted(range(n), key=lambda i: -radii[i].item())
        todo = torch.arange(b)
        for _ in range(attempts):
            m = len(todo)
            xy = torch.zeros(m, n, 2)
            ok_env = torch.ones(m, dtype=torch.bool)
            for k, i in enumerate(order):
                (x0, y0), (x1, y1) = self.REGIONS.get(self.OBJECTS[i].name, DEFAULT_REGION)
                lo, hi = torch.tensor([x0, y0]), torch.tensor([x1, y1])
                cand = lo + self._uniform(env_idx[todo], tries, 2) * (hi - lo)
                ok = torch.ones(m, tries, dtype=torch.bool)
                for j in order[:k]:
                    d = torch.linalg.norm(cand - xy[:, j : j + 1], dim=-1)
                    ok &= d >= radii[i] + radii[j] + LAYOUT_GAP
                ok_env &= ok.any(1)
                xy[:, i] = cand[torch.arange(m), ok.float().argmax(1)]
            out[todo[ok_env]] = xy[ok_env]
            todo = todo[~ok_env]
            if len(todo) == 0:
                return out
        raise RuntimeError(f"{type(self).__name__}: no collision-free layout found; widen REGIONS")

    # ------------------------------------------------------------- state
    def object_features(self) -> torch.Tensor:
        """Object-centric privileged state ``[B, n_objects, 12]`` (see :mod:`.objects`)."""
        poses = self._object_poses()
        static = self._static_features.expand(poses.shape[0], -1, -1)
        return torch.cat([poses, static], dim=-1)

    def pos(self, name: str) -> torch.Tensor:
        return self.actors[name].pose.p

    # --------------------------------------------------------- predicates
    def is_on(self, obj: str, support: str, xy_tol: float | None = None, z_tol: float = 0.012):
        """``obj`` rests on top of ``support`` (a plate or another object)."""
        o, s = self.specs[obj], self.specs[support]
        po, ps = self.pos(obj), self.pos(support)
        dxy = torch.linalg.norm(po[:, :2] - ps[:, :2], dim=-1)
        if xy_tol is None:
            xy_tol = s.half_size[0] if s.shape == "plate" else float(np.hypot(*s.half_size[:2])) * 0.8
        z_goal = ps[:, 2] + s.half_size[2] + o.half_size[2]
        return (dxy <= xy_tol) & ((po[:, 2] - z_goal).abs() <= z_tol)

    def is_in_bin(self, obj: str, bin_name: str):
        """``obj`` is inside the walls of ``bin_name``: below their top, or resting on an object that is.

        v2 adds the second clause. The walls (3.5 cm) are lower than a cube (4 cm), and a cube put
        in after another lands on it; v1 called it outside the bin, the most common failure of
        BothCubesInBin's prompt oracle (docs/results/sarl_ceiling/).
        """
        within, below_top = self._bin_walls(obj, bin_name)
        on_contents = torch.zeros_like(within)
        for other, spec in self.specs.items():
            if other != obj and spec.movable:
                w, b = self._bin_walls(other, bin_name)
                on_contents |= w & b & self.is_on(obj, other)
        return within & (below_top | on_contents)

    def _bin_walls(self, obj: str, bin_name: str) -> tuple[torch.Tensor, torch.Tensor]:
        """(``obj``'s centre is within the bin's inner walls in xy, and below their top)."""
        po, pb = self.pos(obj), self.pos(bin_name)
        inner = O.bin_inner_half(self.specs[bin_name])
        d = (po[:, :2] - pb[:, :2]).abs()
        top = pb[:, 2] + self.specs[bin_name].half_size[2]
        return (d[:, 0] <= inner) & (d[:, 1] <= inner), po[:, 2] <= top

    #: this evaluate() call's is_grasping per object (None outside evaluate(): no memo)
    _grasp_memo: dict[str, torch.Tensor] | None = None

    def is_grasped(self, obj: str):
        return self._grasping(obj)

    def is_released(self, obj: str):
        return ~self._grasping(obj)

    def _grasping(self, obj: str) -> torch.Tensor:
        """``agent.is_grasping(obj)``, computed once per :meth:`evaluate` call and object.

        Why: stages ask it again for "released" (PlaceCube twice per step, Leftmost six times
        for three cubes); each call reads both fingers' contact forces and angles, about 2 ms
        of a ~10 ms base step here. The memo lives only inside one ``evaluate()``: the state is
        the same throughout it, and the next step recomputes.
        """
        memo = self._grasp_memo
        if memo is None:
            return self.agent.is_grasping(self.actors[obj])
        if obj not in memo:
            memo[obj] = self.agent.is_grasping(self.actors[obj])
        return memo[obj]

    def is_static(self, obj: str):
        """``obj`` barely moved over the last STATIC_WINDOW control steps (see STATIC_DISPLACEMENT).

        Displacement, not reported velocity: a resting stack's solver velocity is jitter, while a
        falling, sliding or tipping object moves centimetres in a quarter second.
        """
        hist = self._pose_history[:, self.object_names.index(obj)]
        moved = torch.linalg.norm(hist[..., :3] - hist[:, -1:, :3], dim=-1).amax(-1)
        cos_half = (hist[..., 3:] * hist[:, -1:, 3:]).sum(-1).abs().clamp(max=1.0)
        turned = (2 * torch.acos(cos_half)).amax(-1)
        return (moved <= STATIC_DISPLACEMENT) & (turned <= STATIC_ROTATION)

    def all_of(self, first: torch.Tensor, *rest) -> torch.Tensor:
        """``first & rest[0]() & rest[1]() ...``, asking a later predicate only while some env is still true.

        Why: success needs every condition and is false on most steps, while "released" reads the
        fingers' contacts (about 1 ms a cube and step on the CPU sim). The value is the same as
        computing all of them. A batched sim (``num_envs > 1``) asks all: no host sync per term.
        """
        ok = first
        for predicate in rest:
            if self.num_envs == 1 and not bool(ok.any()):
                break
            ok = ok & predicate()
        return ok

    def is_lifted(self, obj: str, height: float = 0.03):
        return self.pos(obj)[:, 2] >= self.specs[obj].rest_z + height

    # ---------------------------------------------------------- evaluate
    def _evaluate_stages(self) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        """Return (stage flags by name, success)."""
        raise NotImplementedError

    def evaluate(self) -> dict[str, torch.Tensor]:
        self._grasp_memo = {}
        try:
            stages, success = self._evaluate_stages()
        finally:
            self._grasp_memo = None
        if tuple(stages) != self.STAGES:
            raise RuntimeError(f"{type(self).__name__} evaluated stages {tuple(stages)} != STAGES {self.STAGES}")
        return {**{k: v.bool() for k, v in stages.items()}, "success": success.bool()}

    def _get_obs_extra(self, info: dict):
        return dict(tcp_pose=self.agent.tcp.pose.raw_pose, objects=self.object_features().flatten(1))

    def compute_dense_reward(self, obs: Any, action: torch.Tensor, info: dict):
        progress = torch.stack([info[k].float() for k in self.STAGES], dim=-1).sum(-1)
        return progress + info["success"].float()

    def compute_normalized_dense_reward(self, obs: Any, action: torch.Tensor, info: dict):
        return self.compute_dense_reward(obs, action, info) / (len(self.STAGES) + 1)
