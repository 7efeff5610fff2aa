"""The robot interface: what a user implements to put their robot behind SARL's pipeline.

A real robot has cameras, proprio, an arm that takes end-effector commands, and a person (or a
success detector) who says when the task is done; nothing else. :class:`Robot` is those, as
methods a user fills in (docs/robot.md walks through it); :class:`RobotEnv` is the TorchRL
``EnvBase`` over one, with the keys, specs and episode schedule of
:class:`~sarl_torchrl.envs.maniskill.ManiSkillEnv` under ``observation="camera"`` (the firewall: no
object row leaves it, perception estimates them from the scene camera), so every method's stack,
``sarl console`` and training drive either unchanged. :class:`SimRobot` is a ManiSkill task behind
the same interface (``env.robot=sim``): the test that a run through it equals the plain sim's
is what shows the interface carries everything the pipeline uses.

Contract, one control step at a time (``env.robot`` runs are one env: ``env.num_workers=1``):

- ``reset(seed)``: home the arm and lay the scene out; it may block while a person resets the
  table (the seed is the episode's, for a sim's layout; a person may ignore it).
- ``proprio()``: float ``[8]``: TCP position (m), TCP quaternion wxyz, gripper opening (m).
- ``capture(names, depth)``: uint8 ``[3, H, W]`` per camera; with ``depth`` ``(rgb, depth)``,
  depth int16 ``[1, H, W]`` in millimetres along the optical axis.
- ``calibration(name)``: the fixed scene camera's
  :class:`~sarl_torchrl.perception.camera.Calibration` (extrinsics and intrinsics).
- ``act(action)``: float ``[7]``, nominally in ``action_low..action_high``: SARL-Bench's ``pd_ee_delta_pose``
  (position delta, 1 = 0.1 m; axis-angle rotation delta, 1 = 0.1 rad; gripper, +1 open, -1 closed).
  It comes as the policy gives it: the robot clips it to its limits (ManiSkill's controller clips the
  position per axis and the rotation by its norm; a real arm's driver should do no less).
- ``evaluate()``: ``{"success": bool, "fail": bool (optional), <stage>: bool...}``: the success
  detector. A robot without one returns ``success=False`` and runs with ``env.reward_mode=operator``
  (a person labels each episode in ``sarl console``).
"""

from __future__ import annotations

import abc
from typing import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, NonTensor, Unbounded
from torchrl.data.vla.schema import INSTRUCTION_KEY, STATE_KEY
from torchrl.envs import EnvBase

from .schedule import EpisodeSchedule

STATE_DIM = 8
ACTION_DIM = 7


class Robot(abc.ABC):
    """One robot, its task and its cameras (see the module docstring for each method's contract).

    Class attributes a subclass sets: ``instruction`` (the task's language instruction),
    ``max_episode_steps`` (the horizon in control steps), ``objects`` (what perception looks for:
    :class:`~sarl_torchrl.envs.tasks.objects.ObjectSpec` rows, as a SARL-Bench task's ``OBJECTS``) and
    ``object_names``, ``stage_names`` (the stage flags ``evaluate`` returns, in order), ``scene_camera``
    (the fixed camera perception reads), ``cameras`` (all it can capture).
    """

    instruction: str
    max_episode_steps: int
    objects: tuple = ()
    object_names: tuple[str, ...] = ()
    stage_names: tuple[str, ...] = ()
    scene_camera: str = "global"
    cameras: tuple[str, ...] = ("global",)
    name: str = "robot"
    action_low: tuple[float, ...] = (-1.0,) * ACTION_DIM
    action_high: tuple[float, ...] = (1.0,) * ACTION_DIM

    @abc.abstractmethod
    def reset(self, seed: int | None) -> None:
        """Home the arm and lay out the scene for episode seed ``seed``; may wait for a person."""

    @abc.abstractmethod
    def proprio(self) -> torch.Tensor:
        """``[8]``: TCP position, TCP quaternion wxyz, gripper opening (m)."""

    @abc.abstractmethod
    def capture(self, names: Sequence[str], depth: bool = False) -> dict:
        """Frames now: name -> uint8 ``[3, H, W]`` (with ``depth``: ``(rgb, int16 mm [1, H, W])``)."""

    @abc.abstractmethod
    def calibration(self, name: str):
        """The fixed camera ``name``'s :class:`~sarl_torchrl.perception.camera.Calibration`."""

    @abc.abstractmethod
    def act(self, action: torch.Tensor) -> None:
        """Execute one control step of ``action`` ``[7]`` (pd_ee_delta_pose, see the module docstring)."""

    @abc.abstractmethod
    def evaluate(self) -> dict:
        """The success detector: ``{"success": bool, ["fail": bool], <stage>: bool ...}``."""

    def joint_positions(self) -> torch.Tensor:
        """Joint positions ``[dof]``, for VLAs that read them (openpi's pi0 ``qpos``)."""
        raise NotImplementedError(f"{type(self).__name__} gives no joint positions, which this VLA reads (qpos)")

    def frame(self) -> torch.Tensor:
        """A frame ``[H, W, 3]`` uint8 for videos: the scene camera's by default."""
        return self.capture((self.scene_camera,))[self.scene_camera].permute(1, 2, 0).contiguous()

    @property
    def unwrapped(self):
        """What privileged diagnostics may read (a sim's ManiSkill env); a real robot: itself."""
        return self

    @property
    def simulated(self) -> bool:
        """Whether a simulator is behind it (the prompt oracle's diagnostics need one)."""
        return False

    def close(self) -> None:  # noqa: B027 (optional: a robot with nothing to release keeps it)
        """Release the hardware (or the sim)."""


class RobotEnv(EpisodeSchedule, EnvBase):
    """TorchRL env over a :class:`Robot`: the keys and specs of ``ManiSkillEnv(observation="camera")``.

    Args:
        robot: the robot.
        slot_offset: this env's slot among a run's (a robot is one env: 0).
        device: where the tensordicts live.
        owns_robot: close the robot with the env (a user's robot, which a run's training and evaluation
            envs share, is closed at exit instead).
    """

    observation = "camera"
    image_mode = "on_demand"
    num_envs = 1

    def __init__(self, robot: Robot, slot_offset: int = 0, device="cpu", owns_robot: bool = True):
        if not isinstance(robot, Robot):
            raise TypeError(f"RobotEnv needs a sarl_torchrl.envs.robot.Robot, got {type(robot).__name__}")
        for attr in ("instruction", "max_episode_steps"):
            if getattr(robot, attr, None) in (None, ""):
                raise ValueError(f"{type(robot).__name__}.{attr} is not set: a Robot declares its task's {attr}")
        if len(robot.action_low) != ACTION_DIM or len(robot.action_high) != ACTION_DIM:
            raise ValueError(f"{type(robot).__name__}'s action box must be {ACTION_DIM}-d (pd_ee_delta_pose)")
        if robot.scene_camera not in robot.cameras:
            raise ValueError(
                f"{type(robot).__name__}.scene_camera={robot.scene_camera!r} is not among its cameras {robot.cameras}"
            )
        super().__init__(device=device, batch_size=torch.Size([]))
        self.robot, self.owns_robot = robot, bool(owns_robot)
        self.env_id = str(robot.name)
        self.instruction = str(robot.instruction)
        self.max_episode_steps = int(robot.max_episode_steps)
        self.camera = robot.scene_camera
        self.stage_names = tuple(robot.stage_names)
        self.object_names = tuple(robot.object_names)
        self.has_objects = bool(robot.objects)  # perception can estimate object rows
        self.slot_offset = int(slot_offset)
        self._elapsed = 0
        self._init_schedule(self.batch_size)
        self._make_specs()

    # ------------------------------------------------------------------ facts
    @property
    def unwrapped(self):
        return self.robot.unwrapped

    @property
    def simulated(self) -> bool:
        return self.robot.simulated

    @property
    def declared_objects(self) -> tuple:
        return tuple(self.robot.objects)

    @property
    def cameras(self) -> tuple[str, ...]:
        return tuple(self.robot.cameras)

    def calibration(self, name: str | None = None):
        return self.robot.calibration(self.camera if name is None else name)

    def _make_specs(self) -> None:
        dev = self.device
        flag = lambda: Categorical(2, shape=(1,), dtype=torch.bool, device=dev)  # noqa: E731
        spec = {
            "observation": Composite({STATE_KEY[1]: Unbounded((STATE_DIM,), device=dev)}, device=dev),
            INSTRUCTION_KEY: NonTensor(shape=(), example_data=self.instruction, device=dev),
            "success": flag(),
            "episode_index": Unbounded((1,), dtype=torch.long, device=dev),
            "episode_seed": Unbounded((1,), dtype=torch.long, device=dev),
        }
        if self.stage_names:
            spec["stages"] = Composite({k: flag() for k in self.stage_names}, device=dev)
        self.observation_spec = Composite(spec, device=dev)
        low = torch.as_tensor(self.robot.action_low, dtype=torch.float32, device=dev)
        high = torch.as_tensor(self.robot.action_high, dtype=torch.float32, device=dev)
        self.action_spec = Bounded(low, high, shape=(ACTION_DIM,), device=dev)
        self.reward_spec = Unbounded((1,), device=dev)
        self.done_spec = Composite({k: flag() for k in ("done", "terminated", "truncated")}, device=dev)

    @property
    def image_spec(self) -> Bounded:
        rgb = self.render_image()
        return Bounded(0, 255, shape=rgb.shape, dtype=torch.uint8, device=self.device)

    # ------------------------------------------------------------ observation
    def proprio(self) -> torch.Tensor:
        return self._tensor(self.robot.proprio(), torch.float32, (STATE_DIM,), "proprio()")

    def render_image(self) -> torch.Tensor:
        return self.render_cameras((self.camera,))[self.camera]

    def render_cameras(self, names, depth: bool = False) -> dict:
        unknown = [n for n in names if n not in self.robot.cameras]
        if unknown:
            raise KeyError(f"{self.env_id} has no camera(s) {unknown}; cameras: {self.robot.cameras}")
        frames = self.robot.capture(tuple(names), depth)
        out = {}
        for n in names:
            f = frames[n]
            if depth:
                rgb, d = f
                out[n] = (self._image(rgb, n), self._tensor(d, torch.int16, None, f"capture({n!r}) depth"))
            else:
                out[n] = self._image(f, n)
        return out

    def joint_positions(self) -> torch.Tensor:
        return torch.as_tensor(self.robot.joint_positions(), device=self.device)

    def render_frame(self) -> torch.Tensor:
        return torch.as_tensor(self.robot.frame(), device=self.device)

    def _image(self, rgb, name: str) -> torch.Tensor:
        rgb = torch.as_tensor(rgb, device=self.device)
        if rgb.dtype != torch.uint8 or rgb.ndim != 3 or rgb.shape[0] != 3:
            raise ValueError(
                f"{type(self.robot).__name__}.capture({name!r}) must give uint8 [3, H, W], got {rgb.dtype} {tuple(rgb.shape)}"
            )
        return rgb

    def _tensor(self, x, dtype, shape, what: str) -> torch.Tensor:
        t = torch.as_tensor(x, device=self.device)
        if shape is not None and tuple(t.shape) != shape:
            raise ValueError(f"{type(self.robot).__name__}.{what} must have shape {shape}, got {tuple(t.shape)}")
        return t.to(dtype)

    def _observe(self, info: dict) -> TensorDictBase:
        missing = [k for k in ("success", *self.stage_names) if k not in info]
        if missing:
            raise KeyError(f"{type(self.robot).__name__}.evaluate() gave no {missing}")
        flag = lambda k: torch.as_tensor(bool(info[k]), device=self.device).reshape(1)  # noqa: E731
        out = TensorDict({"observation": TensorDict({"state": self.proprio()})}, device=self.device)
        out["success"] = flag("success")
        if self.stage_names:
            out["stages"] = TensorDict({k: flag(k) for k in self.stage_names})
        out.set_non_tensor(INSTRUCTION_KEY, self.instruction)
        out["episode_index"] = self._episode.clone()
        out["episode_seed"] = self._episode_seed.clone()
        return out

    # ---------------------------------------------------------------- step/reset
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        self.robot.reset(self._reset_seed([0]))
        self._elapsed = 0
        out = self._observe(self.robot.evaluate())
        zeros = torch.zeros(1, dtype=torch.bool, device=self.device)
        out.update({"done": zeros, "terminated": zeros.clone(), "truncated": zeros.clone()})
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action").to(self.device)
        self.robot.act(action)  # as the policy gives it: the robot clips to its own limits (ManiSkill: per controller)
        self._elapsed += 1
        info = self.robot.evaluate()
        out = self._observe(info)
        success, fail = bool(info["success"]), bool(info.get("fail", False))
        out["reward"] = torch.tensor([float(success) - float(fail)], device=self.device)  # ManiSkill's sparse reward
        terminated = torch.tensor([success or fail], device=self.device)
        truncated = torch.tensor([self._elapsed >= self.max_episode_steps], device=self.device)
        out.update({"terminated": terminated, "truncated": truncated, "done": terminated | truncated})
        return out

    def close(self, *, raise_if_closed: bool = True):
        try:
            if self.owns_robot:
                self.robot.close()
        finally:
            super().close(raise_if_closed=raise_if_closed)


class SimRobot(Robot):
    """A ManiSkill task behind the robot interface (``env.robot=sim``): what the pipeline gets from a
    real robot, from the sim, so that a run through :class:`RobotEnv` can be checked against the plain
    sim's. Only ``evaluate`` (the success detector) and :attr:`unwrapped` (the prompt oracle's
    diagnostics) read the simulator's state.

    Args:
        task: a registered ManiSkill env id.
        image_size: the scene camera's side.
        camera_sizes: other cameras a VLA reads (name -> side), as ``ManiSkillEnv``'s.
        sim_backend: ManiSkill's.
    """

    def __init__(self, task: str, image_size: int = 64, camera_sizes: dict | None = None, sim_backend: str = "cpu"):
        from .maniskill import ManiSkillEnv

        self._sim = ManiSkillEnv(
            task, sim_backend=sim_backend, image_size=image_size, camera_sizes=camera_sizes, observation="camera", device="cpu"
        )
        s = self._sim
        self.name, self.instruction, self.max_episode_steps = task, s.instruction, s.max_episode_steps
        self.objects, self.object_names, self.stage_names = s.declared_objects, s.object_names, s.stage_names
        self.scene_camera, self.cameras = s.camera, s.cameras
        space = s.unwrapped.single_action_space
        self.action_low, self.action_high = tuple(space.low.tolist()), tuple(space.high.tolist())
        self._info: dict | None = None

    def reset(self, seed: int | None) -> None:
        self._sim.unwrapped.reset(seed=seed, options={})
        self._info = None

    def proprio(self) -> torch.Tensor:
        return self._sim.proprio()

    def capture(self, names, depth: bool = False) -> dict:
        return self._sim.render_cameras(names, depth=depth)

    def calibration(self, name: str):
        return self._sim.calibration(name)

    def act(self, action: torch.Tensor) -> None:
        *_, info = self._sim.unwrapped.step(action.reshape(1, -1))
        self._info = info  # what ManiSkill's step evaluated (evaluate() is pure: the same again)

    def evaluate(self) -> dict:
        info = self._sim.unwrapped.evaluate() if self._info is None else self._info
        return {k: bool(v.reshape(-1)[0]) for k, v in info.items() if isinstance(v, torch.Tensor) and v.dtype == torch.bool}

    def joint_positions(self) -> torch.Tensor:
        return self._sim.joint_positions()

    def frame(self) -> torch.Tensor:
        return self._sim.render_frame()

    @property
    def unwrapped(self):
        return self._sim.unwrapped

    @property
    def simulated(self) -> bool:
        return True

    def close(self) -> None:
        self._sim.close()
