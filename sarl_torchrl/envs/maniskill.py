"""ManiSkillEnv: a torch-native TorchRL ``EnvBase`` over any ManiSkill3 env id.

TorchRL has no ManiSkill wrapper (pytorch/rl issue 2736) and ``GymWrapper`` does not see that
ManiSkill envs are vectorized (partial resets fail, final observations differ), so this talks to
the ManiSkill ``BaseEnv`` directly: torch tensors in and out on the sim's device, a batch
dimension for GPU-batched sims, partial resets through ``"_reset"``, and its own time limit from
the registered horizon (``truncated``), next to ManiSkill's ``terminated`` (success or fail).

Output keys use TorchRL's VLA vocabulary (:mod:`torchrl.data.vla.schema`):

- ``("observation", "state")``: float ``[*B, 8]``, TCP position (3), TCP quaternion wxyz (4),
  gripper width (1).
- ``("observation", "objects")``: float ``[*B, N, 12]``, object-centric privileged state of
  SARL-Bench tasks (pose, half size, colour id, shape id); absent for envs that have no
  ``object_features()``, and with ``observation="camera"`` (the firewall: no simulator state leaves).
- ``("observation", "image")``: uint8 ``[*B, 3, H, W]`` from the scene camera (``camera``,
  "global" in SARL-Bench), only when ``image="step"``. With ``image="on_demand"`` the image is
  not in the specs and :meth:`ManiSkillEnv.render_image` produces it when a caller (the VLA
  transform, at decision points) needs it: a frame costs ~55 ms on software Vulkan, ~100x a
  physics step.
- ``"language_instruction"``: the task instruction (``NonTensorData``).
- ``"success"`` ``[*B, 1]`` and ``("stages", <name>)`` ``[*B, 1]``: the task's evaluation flags.
- ``"episode_index"`` / ``"episode_seed"`` int64 ``[*B, 1]``: which episode of a schedule
  (:class:`~sarl_torchrl.envs.schedule.EpisodeSchedule`) is running and the seed it was reset with
  (-1 when no schedule is set).

With ``num_envs == 1`` (the CPU sim's only option) the batch size is ``[]``, so that TorchRL's
``ParallelEnv`` can run several of them in processes; with ``num_envs > 1`` (GPU sim) it is
``[num_envs]``.
"""

from __future__ import annotations

import gc
import os
import warnings
from typing import Literal

import gymnasium as gym
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, NonTensor, Unbounded
from torchrl.data.vla.schema import IMAGE_KEY, INSTRUCTION_KEY, STATE_KEY
from torchrl.envs import EnvBase

from .schedule import EpisodeSchedule

_FROZEN_IN: int | None = None  # the process whose heap _freeze_heap_once froze


def _freeze_heap_once() -> None:
    """Leave ManiSkill's per-rebuild garbage collections only the objects made since the first env.

    ManiSkill runs a full ``gc.collect()`` at every scene rebuild (here each reset:
    ``fresh_scene``), and a full collection walks every object the process holds: torch's,
    torchrl's, a VLM's, a test session's. Measured 0.42 s a reset in a CLI run, a fifth of a short
    DSRL run. Once per process, before its first scene, what exists is collected and then moved to
    Python's permanent generation (``gc.freeze``); scenes and everything made later are collected
    as before.
    """
    global _FROZEN_IN
    if _FROZEN_IN != os.getpid():
        gc.collect()
        gc.freeze()
        _FROZEN_IN = os.getpid()


OBJECTS_KEY = ("observation", "objects")
#: Object rows estimated from the camera (:class:`~sarl_torchrl.transforms.perception.PerceptionTransform`), same format.
PERCEIVED_KEY = ("observation", "perceived_objects")
STATE_DIM = 8

ImageMode = Literal["none", "step", "on_demand"]
Observation = Literal["state", "camera"]


def _import_tasks() -> None:
    # Registers mani_skill's own envs, SARL-Bench and the VLA's pretraining scenes with gymnasium.
    import mani_skill.envs  # noqa: F401

    import sarl_torchrl.envs.tasks  # noqa: F401
    import sarl_torchrl.envs.tasks.pretrain_scenes  # noqa: F401


def registered_horizon(env_id: str) -> int | None:
    from mani_skill.utils.registration import REGISTERED_ENVS

    spec = REGISTERED_ENVS.get(env_id)
    return None if spec is None else spec.max_episode_steps


def task_class(task: str):
    """The registered ManiSkill env class of ``task`` (None if unknown)."""
    from mani_skill.utils.registration import REGISTERED_ENVS

    _import_tasks()
    spec = REGISTERED_ENVS.get(task)
    return None if spec is None else spec.cls


def task_high_level_step(task: str) -> int | None:
    """The task's own decision length (``HIGH_LEVEL_STEP`` on its class), if it declares one."""
    value = getattr(task_class(task), "HIGH_LEVEL_STEP", None)
    return None if value is None else int(value)


class ManiSkillEnv(EpisodeSchedule, EnvBase):
    """TorchRL env over a ManiSkill3 task.

    Args:
        env_id: a registered ManiSkill env id (``"SARL-PlaceCubeOnPlate-v2"``, ``"PickCube-v1"``...).
        num_envs: parallel sims in one process (GPU backend only; the CPU sim allows 1).
        sim_backend: ``"cpu"``, ``"gpu"`` or ``"auto"`` (ManiSkill's choice).
        control_mode: ManiSkill controller; SARL-Bench uses ``"pd_ee_delta_pose"``.
        reward_mode: ``"sparse"`` (success), ``"dense"`` / ``"normalized_dense"`` (stage progress
            on SARL-Bench), ``"none"``.
        image: ``"none"``, ``"step"`` (image in every observation) or ``"on_demand"``.
        camera: the sensor camera the image comes from.
        image_size: square image side (SARL-Bench tasks build their camera at this size; other
            envs get their camera's configured size overridden).
        max_episode_steps: horizon in base steps; defaults to the registered one.
        instruction: overrides the task's language instruction (required for envs without one:
            the env id is used then, with a warning).
        env_kwargs: extra keyword arguments for ``gym.make``.
        fresh_scene: rebuild the scene at every reset (ManiSkill's ``reconfiguration_freq=1``), so
            that an episode depends on its seed and actions only, not on the episodes before it
            (PhysX keeps contact caches otherwise). Resumed runs then equal uninterrupted ones.
            Costs ~0.2 s per reset on CPU; batched envs (``num_envs > 1``) are not rebuilt.
        slot_offset: this env's first slot among all envs of a run (worker ``w`` of a
            ``ParallelEnv`` of ``num_envs``-env workers: ``w * num_envs``), to pick its share of
            an episode schedule.
        camera_sizes: cameras a VLA reads (name -> square side, or None for the camera's own):
            SARL-Bench's wrist camera ``"hand"`` is built only when asked for (default side 128);
            a camera the env does not have is an error.
        observation: ``"state"`` (the simulator's object rows leave the env, privileged) or
            ``"camera"``: what leaves it is what a real robot has (proprio, the instruction, images
            rendered on demand, reward, done, success); object rows then come from perception
            (:class:`~sarl_torchrl.transforms.perception.PerceptionTransform`). The task's reward
            and success code still read the simulator, as a real robot's success detector would.
    """

    def __init__(
        self,
        env_id: str,
        *,
        num_envs: int = 1,
        sim_backend: str = "cpu",
        control_mode: str | None = "pd_ee_delta_pose",
        reward_mode: str = "sparse",
        image: ImageMode = "none",
        camera: str = "global",
        image_size: int = 64,
        max_episode_steps: int | None = None,
        instruction: str | None = None,
        env_kwargs: dict | None = None,
        device=None,
        fresh_scene: bool = True,
        slot_offset: int = 0,
        camera_sizes: dict[str, int | None] | None = None,
        observation: Observation = "state",
    ):
        if observation not in ("state", "camera"):
            raise ValueError(f"observation must be 'state' or 'camera', got {observation!r}")
        if image not in ("none", "step", "on_demand"):
            raise ValueError(f"image must be 'none', 'step' or 'on_demand', got {image!r}")
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if num_envs > 1 and sim_backend == "cpu":
            raise ValueError(
                "ManiSkill's CPU sim runs one env per process: use num_envs=1 with TorchRL's "
                "ParallelEnv, or sim_backend='gpu' for num_envs > 1"
            )
        _import_tasks()
        kwargs = dict(env_kwargs or {})
        kwargs.update(
            num_envs=num_envs, sim_backend=sim_backend, obs_mode="none", reward_mode=reward_mode, render_mode="rgb_array"
        )
        if fresh_scene and num_envs == 1:
            # PhysX keeps contact caches across resets: without a rebuilt scene an episode after a
            # grasp differs (by millimetres) from the same seed's episode in a new process, so a
            # resumed run would drift from an uninterrupted one. ~0.2 s per reset (measured).
            kwargs.setdefault("reconfiguration_freq", 1)
        if control_mode is not None:
            kwargs["control_mode"] = control_mode
        from sarl_torchrl.envs.tasks import TASKS

        extra = {str(k): (None if v is None else int(v)) for k, v in (camera_sizes or {}).items() if str(k) != camera}
        if env_id in TASKS:
            unknown = sorted(set(extra) - {"hand"})
            if unknown:
                raise ValueError(f"{env_id} has no camera(s) {unknown}; cameras: ('global', 'hand')")
            kwargs.setdefault("camera_size", image_size)
            if "hand" in extra:
                kwargs.setdefault("hand_camera_size", extra.pop("hand") or 128)
        sizes = {camera: image_size} if image != "none" and env_id not in TASKS else {}
        sizes |= {c: v for c, v in extra.items() if v is not None}
        if sizes:
            kwargs.setdefault("sensor_configs", {c: dict(width=v, height=v) for c, v in sizes.items()})
        _freeze_heap_once()
        try:
            self._env = gym.make(env_id, **kwargs).unwrapped
        except gym.error.Error as err:
            raise ValueError(f"cannot make ManiSkill env {env_id!r}: {err}") from err
        except AttributeError as err:  # ManiSkill reads an unknown sensor_configs key as a camera attribute
            if "CameraConfig" not in str(err):
                raise
            raise ValueError(f"{env_id} has no camera among {sorted(extra)} ({err})") from err
        u = self._env
        self.env_id = env_id
        self.num_envs = num_envs
        self.image_mode: ImageMode = image
        self.camera = camera
        if image != "none" and camera not in u._sensors:
            raise ValueError(f"{env_id} has no camera {camera!r}; cameras: {tuple(u._sensors)}")
        missing = [c for c in (camera_sizes or {}) if c not in u._sensors]
        if missing:
            raise ValueError(f"{env_id} has no camera(s) {missing}; cameras: {tuple(u._sensors)}")
        self.max_episode_steps = int(max_episode_steps or registered_horizon(env_id) or 0)
        if self.max_episode_steps <= 0:
            raise ValueError(f"{env_id} has no registered horizon: pass max_episode_steps")
        if instruction is None:
            instruction = getattr(u, "language_instruction", None)
            if instruction is None:
                warnings.warn(f"{env_id} has no language instruction; using the env id", stacklevel=2)
                instruction = env_id
        self.instruction = instruction
        self.has_objects = hasattr(u, "object_features")  # the task can give privileged object rows
        self.observation: Observation = observation

        batch = torch.Size([]) if num_envs == 1 else torch.Size([num_envs])
        super().__init__(device=device if device is not None else u.device, batch_size=batch)
        self._sim_device = u.device
        u.reset(seed=0)
        info = u.evaluate()
        self.stage_names = tuple(
            k for k, v in info.items() if k not in ("success", "fail") and isinstance(v, torch.Tensor) and v.dtype == torch.bool
        )
        self.object_names = tuple(getattr(u, "object_names", ()))
        self._make_specs()
        self.slot_offset = int(slot_offset)
        self._init_schedule(batch)

    # ------------------------------------------------------------------ specs
    @property
    def unwrapped(self):
        """The ManiSkill ``BaseEnv`` (privileged state for scripted skills, rendering, videos)."""
        return self._env

    def _make_specs(self) -> None:
        b = self.batch_size
        dev = self.device
        obs = {STATE_KEY[1]: Unbounded((*b, STATE_DIM), device=dev)}
        if self.has_objects and self.observation == "state":
            n = len(self._env.OBJECTS) if hasattr(self._env, "OBJECTS") else self._env.object_features().shape[1]
            obs[OBJECTS_KEY[1]] = Unbounded((*b, n, 12), device=dev)
        if self.image_mode == "step":
            obs[IMAGE_KEY[1]] = self._image_spec()
        spec = {
            "observation": Composite(obs, shape=b, device=dev),
            INSTRUCTION_KEY: NonTensor(shape=b, example_data=self.instruction, device=dev),
            "success": Categorical(2, shape=(*b, 1), dtype=torch.bool, device=dev),
            "episode_index": Unbounded((*b, 1), dtype=torch.long, device=dev),
            "episode_seed": Unbounded((*b, 1), dtype=torch.long, device=dev),
        }
        if self.stage_names:
            spec["stages"] = Composite(
                {k: Categorical(2, shape=(*b, 1), dtype=torch.bool, device=dev) for k in self.stage_names},
                shape=b,
                device=dev,
            )
        self.observation_spec = Composite(spec, shape=b, device=dev)
        space = self._env.single_action_space
        self.action_spec = Bounded(
            torch.as_tensor(space.low, device=dev).expand(*b, *space.shape),
            torch.as_tensor(space.high, device=dev).expand(*b, *space.shape),
            shape=(*b, *space.shape),
            device=dev,
        )
        self.reward_spec = Unbounded((*b, 1), device=dev)
        self.done_spec = Composite(
            {k: Categorical(2, shape=(*b, 1), dtype=torch.bool, device=dev) for k in ("done", "terminated", "truncated")},
            shape=b,
            device=dev,
        )

    def _image_spec(self) -> Bounded:
        cam = self._env._sensors[self.camera]
        h, w = cam.config.height, cam.config.width
        return Bounded(0, 255, shape=(*self.batch_size, 3, h, w), dtype=torch.uint8, device=self.device)

    @property
    def image_spec(self) -> Bounded:
        """Spec of the image :meth:`render_image` returns (for transforms that add it on demand)."""
        return self._image_spec()

    # ------------------------------------------------------------ observation
    def _unbatch(self, x: torch.Tensor) -> torch.Tensor:
        x = x.to(self.device)
        return x[0] if self.num_envs == 1 else x

    def proprio(self) -> torch.Tensor:
        """8-d proprio ``[*B, 8]``: TCP pose and gripper width (last two joints summed)."""
        a = self._env.agent
        width = a.robot.get_qpos()[:, -2:].sum(-1, keepdim=True)
        return self._unbatch(torch.cat([a.tcp.pose.raw_pose, width], -1))

    def render_image(self) -> torch.Tensor:
        """Render the scene camera now: uint8 ``[*B, 3, H, W]``."""
        return self.render_cameras((self.camera,))[self.camera]

    @property
    def simulated(self) -> bool:
        """A simulator is behind it (the prompt oracle's diagnostics may read it); a ``RobotEnv``'s may not be."""
        return True

    @property
    def declared_objects(self) -> tuple:
        """The objects the task declares (``OBJECTS`` on its class: kind, size, colour), what perception looks for."""
        return tuple(getattr(self._env, "OBJECTS", ()))

    def calibration(self, name: str | None = None):
        """Camera ``name``'s (default: the scene camera's) :class:`~sarl_torchrl.perception.camera.Calibration`,
        from its configured pose and field of view: what a real camera's calibration gives, nothing more."""
        from ..perception.camera import Calibration

        name = self.camera if name is None else name
        if name not in self._env._sensors:
            raise KeyError(f"{self.env_id} has no camera {name!r}; cameras: {tuple(self._env._sensors)}")
        config = self._env._sensors[name].config
        if config.mount is not None or config.fov is None:
            raise ValueError(
                f"{self.env_id}'s camera {name!r} moves with the robot or has no fov: perception needs a fixed camera"
            )
        return Calibration.from_pose(config.pose.raw_pose, config.fov)

    @property
    def cameras(self) -> tuple[str, ...]:
        """The env's sensor cameras (what :meth:`render_cameras` can render)."""
        return tuple(self._env._sensors)

    def render_cameras(self, names, depth: bool = False) -> dict[str, torch.Tensor]:
        """Render the named cameras now (one scene update): name -> uint8 ``[*B, 3, H, W]``; with
        ``depth``, name -> ``(rgb, depth)``, depth int16 ``[*B, 1, H, W]`` in millimetres along the
        optical axis (what an RGB-D camera gives; ~5 ms more a frame here)."""
        u = self._env
        for obj in getattr(u, "_hidden_objects", ()):
            obj.hide_visual()
        u.scene.update_render(update_sensors=True, update_human_render_cameras=False)
        out = {}
        for name in names:
            if name not in u._sensors:
                raise KeyError(f"{self.env_id} has no camera {name!r}; cameras: {tuple(u._sensors)}")
            cam = u._sensors[name]
            cam.capture()
            obs = cam.get_obs(rgb=True, depth=depth, position=False, segmentation=False)
            rgb = self._unbatch(obs["rgb"][..., :3].permute(0, 3, 1, 2).contiguous())
            out[name] = (rgb, self._unbatch(obs["depth"].permute(0, 3, 1, 2).contiguous())) if depth else rgb
        return out

    def joint_positions(self) -> torch.Tensor:
        """The robot's joint positions ``[*B, dof]`` (Panda: 7 arm joints, 2 fingers)."""
        return self._unbatch(self._env.agent.robot.get_qpos())

    def render_frame(self) -> torch.Tensor:
        """A human-view frame ``[*B, H, W, 3]`` uint8 for videos (the high-resolution camera)."""
        frame = self._env.render()
        if not isinstance(frame, torch.Tensor):
            frame = torch.as_tensor(frame)
        return self._unbatch(frame[..., :3])

    def _observe(self, info: dict | None = None) -> TensorDictBase:
        u = self._env
        info = u.evaluate() if info is None else info
        obs = {"state": self.proprio()}
        if self.has_objects and self.observation == "state":
            obs["objects"] = self._unbatch(u.object_features())
        if self.image_mode == "step":
            obs["image"] = self.render_image()
        out = TensorDict(
            {"observation": TensorDict(obs, batch_size=self.batch_size)}, batch_size=self.batch_size, device=self.device
        )
        out["success"] = self._unbatch(info["success"].bool()).unsqueeze(-1)
        if self.stage_names:
            out["stages"] = TensorDict(
                {k: self._unbatch(info[k].bool()).unsqueeze(-1) for k in self.stage_names}, batch_size=self.batch_size
            )
        out.set_non_tensor(INSTRUCTION_KEY, self.instruction)
        out["episode_index"] = self._episode.clone()
        out["episode_seed"] = self._episode_seed.clone()
        return out

    # ---------------------------------------------------------------- step/reset
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        u = self._env
        options = {}
        reset = None if tensordict is None else tensordict.get("_reset", None)
        if reset is not None and self.num_envs > 1:
            idx = reset.reshape(self.num_envs).nonzero().squeeze(-1)
            if idx.numel() == 0:
                idx = torch.arange(self.num_envs)
            options["env_idx"] = idx.to(self._sim_device)
        seed = self._reset_seed(options["env_idx"].tolist() if "env_idx" in options else list(range(self.num_envs)))
        u.reset(seed=seed, options=options)
        out = self._observe()
        zeros = torch.zeros((*self.batch_size, 1), dtype=torch.bool, device=self.device)
        out.update({"done": zeros, "terminated": zeros.clone(), "truncated": zeros.clone()})
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        u = self._env
        action = tensordict.get("action").to(self._sim_device)
        if self.num_envs == 1:
            action = action.unsqueeze(0)
        _, reward, terminated, _, info = u.step(action)
        truncated = u.elapsed_steps >= self.max_episode_steps
        out = self._observe(info)
        terminated = self._unbatch(terminated.bool()).unsqueeze(-1)
        truncated = self._unbatch(truncated.bool()).unsqueeze(-1)
        out["reward"] = self._unbatch(reward.float()).unsqueeze(-1)
        out["terminated"] = terminated
        out["truncated"] = truncated
        out["done"] = terminated | truncated
        return out

    def close(self, *, raise_if_closed: bool = True):
        try:
            self._env.close()
        finally:
            super().close(raise_if_closed=raise_if_closed)
