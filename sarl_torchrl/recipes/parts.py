"""The ``make_*`` helpers every method's script builds its run from (TorchRL's ``sota-implementations`` ``utils.py``).

- :func:`start_run`: seeds, threads, the user's modules and the config checks, before anything is built;
- :func:`make_task`: the run's VLA, a ManiSkillEnv describing the task, and the numbers the
  schedule derives from it (decision length, horizon in decisions, discount);
- :func:`make_workers_env`: ``env.num_workers`` (evaluation: ``eval.num_workers``) stacks of a
  method's worker transforms over their own ManiSkillEnv: the one stack in this process, or a
  ``ParallelEnv`` of processes. A method's script puts its learner-side transforms (SARL's prompt
  space) over it, in the one function that builds its env for training and evaluation alike;
- :func:`network_kwargs`: the encoder/MLP settings every learner's networks take.

The episode seeds: training episode ``e`` of seed ``s`` is reset from ``s * TRAIN_SEED_STRIDE + e``,
evaluation episode ``i`` from ``EVAL_SEED_BASE + i`` (the same layouts for every method and seed),
demo episode ``i`` from ``DEMO_SEED_BASE + i``.
"""

from __future__ import annotations

import functools
import random
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from omegaconf import DictConfig
from torchrl.envs import Compose, EnvBase, TransformedEnv

from ..configs.checks import ConfigError, validate
from ..envs.maniskill import OBJECTS_KEY, PERCEIVED_KEY, ManiSkillEnv
from ..episodes import make_workers
from ..factories import check_parts, high_level_step, import_user_modules, make_vla, vla_cameras

TRAIN_SEED_STRIDE = 100_003
EVAL_SEED_BASE = 7_000_000
DEMO_SEED_BASE = 9_000_000

#: ``worker_transforms(cfg, base, vla, evaluation, on_base_step) -> list``: a method's transforms over
#: each worker's ManiSkillEnv; a module-level function, so worker processes can build their stack from it.
WorkerTransforms = Callable[..., list]


def start_run(cfg: DictConfig, command: str = "train") -> None:
    """Seed torch, NumPy and Python from ``seed``, set ``threads``, import ``env.imports``, check the config."""
    seed = int(cfg.seed)
    torch.manual_seed(seed)
    random.seed(seed)
    np.random.seed(seed)
    torch.set_num_threads(int(cfg.threads))
    import_user_modules(cfg)  # env.imports: the user's task modules
    validate(cfg, command)  # the CLI's checks, also for runs built in Python (ConfigError is a ValueError)


@dataclass
class Task:
    """The task as a run sees it. With one worker, ``base`` is the env the run steps; with several,
    it only describes the task (specs, instruction, stages, horizon) and each worker makes its own."""

    vla: object
    base: ManiSkillEnv
    high_level_step: int  # base steps per decision
    horizon: int  # in base steps
    decision_horizon: int  # H in the high-level MDP's own steps: paper Table "MDP Definition"
    gamma: float  # sac.discount, else 1 - 1/H


def make_task(cfg: DictConfig, camera_size: int) -> Task:
    vla = make_vla(cfg, int(cfg.seed))
    base = make_base_env(cfg, image_size=camera_size, vla=vla)
    check_parts(vla, base)
    hls, horizon = high_level_step(cfg, cfg.task), int(base.max_episode_steps)
    dh = -(-horizon // hls)
    gamma = float(cfg.sac.discount) if cfg.sac.discount is not None else 1.0 - 1.0 / dh
    return Task(vla, base, hls, horizon, dh, gamma)


def base_reward_mode(cfg: DictConfig) -> str:
    """The reward mode the ManiSkill env itself computes: ``stage_progress`` (:class:`StageProgressReward`) and
    ``operator`` (:class:`OperatorReward`) are transforms over the sparse reward, not ManiSkill modes."""
    return "sparse" if cfg.env.reward_mode in ("stage_progress", "operator") else str(cfg.env.reward_mode)


def make_base_env(
    cfg: DictConfig,
    worker: int = 0,
    image_size: int | None = None,
    vla=None,
    task: str | None = None,
    reward_mode: str | None = None,
    num_envs: int | None = None,
) -> EnvBase:
    """The run's base env: a ManiSkillEnv (a stage-progress reward is computed on top of the sparse one),
    ``env.num_envs`` sims in one process (ManiSkill's GPU sim batches them), as worker ``worker``,
    its camera at ``image_size`` (default: the Q-function's ``outer_policy.image_resolution``),
    with the cameras ``vla`` reads; or, with ``env.robot``, a :class:`~sarl_torchrl.envs.robot.RobotEnv`.
    ``task``, ``reward_mode`` and ``num_envs`` default to the run's."""
    reward = base_reward_mode(cfg) if reward_mode is None else reward_mode
    task = cfg.task if task is None else task
    n = int(cfg.env.get("num_envs", 1)) if num_envs is None else int(num_envs)
    size = scene_camera_size(cfg, int(cfg.outer_policy.image_resolution[0]) if image_size is None else int(image_size))
    cameras = None if vla is None else vla_cameras(vla)
    if cfg.env.get("robot") is not None:
        from ..envs.robot import RobotEnv

        return RobotEnv(make_robot(cfg, task, size, cameras), slot_offset=worker, owns_robot=cfg.env.robot == "sim")
    # device="cpu": the tensordicts live where the learner and the VLA do (a GPU sim's tensors are moved).
    return ManiSkillEnv(
        task,
        num_envs=n,
        sim_backend=cfg.env.sim_backend,
        reward_mode=reward,
        image_size=size,
        slot_offset=worker * n,
        device="cpu",
        camera_sizes=cameras,
        observation=observation(cfg),
    )


_ROBOTS: dict[str, object] = {}  # a user's robot, one per process: training and evaluation share the hardware


def make_robot(cfg: DictConfig, task: str, image_size: int, camera_sizes=None):
    """``env.robot``: ``sim`` (:class:`~sarl_torchrl.envs.robot.SimRobot`: the task's sim behind the robot
    interface, a new one per env like a ManiSkillEnv), or a config with ``_target_`` (the user's
    :class:`~sarl_torchrl.envs.robot.Robot` subclass and its arguments), made once per process."""
    from omegaconf import OmegaConf

    from ..envs.robot import Robot, SimRobot

    spec = cfg.env.robot
    if spec == "sim":
        return SimRobot(task, image_size=image_size, camera_sizes=camera_sizes, sim_backend=cfg.env.sim_backend)
    if not (isinstance(spec, DictConfig) and spec.get("_target_")):
        raise ConfigError(
            f"env.robot={spec} is not allowed: it must be sim or a config with env.robot._target_=<module.RobotClass>"
        )
    key = OmegaConf.to_yaml(spec)
    if key not in _ROBOTS:
        import atexit

        from hydra.utils import instantiate

        robot = instantiate(spec)
        if not isinstance(robot, Robot):
            raise ConfigError(
                f"env.robot._target_={spec._target_} is not allowed: it made a {type(robot).__name__}, not a "
                "sarl_torchrl.envs.robot.Robot subclass"
            )
        atexit.register(robot.close)
        _ROBOTS[key] = robot
    return _ROBOTS[key]


def make_workers_env(
    cfg: DictConfig,
    worker_transforms: WorkerTransforms,
    camera_size: int,
    *,
    evaluation: bool,
    task: Task,
    on_base_step: Callable[[ManiSkillEnv], Callable] | None = None,
) -> EnvBase:
    """A method's worker stacks (see the module docstring). With one worker the stack runs in this
    process, over ``task.base`` for training or a new ManiSkillEnv for evaluation, and
    ``on_base_step(base)`` gives its VLA transform's per-base-step callback (video); worker
    processes each build their own VLA and record nothing."""
    n = num_workers(cfg, evaluation)
    if n == 1:
        base = make_base_env(cfg, image_size=camera_size, vla=task.vla) if evaluation else task.base
        grab = None if on_base_step is None else on_base_step(base)
        return TransformedEnv(base, Compose(*worker_transforms(cfg, base, task.vla, evaluation, grab)))
    return make_workers(functools.partial(_build_worker, worker_transforms, camera_size, cfg, evaluation), n)


def num_workers(cfg: DictConfig, evaluation: bool = False) -> int:
    """``env.num_workers``; for evaluation ``eval.num_workers`` if set (evaluation is isolated, so it may use more)."""
    n = cfg.eval.get("num_workers") if evaluation else None
    return int(n or cfg.env.get("num_workers", 1))


def first_layout(cfg: DictConfig) -> int:
    """The first evaluation layout (``eval.first_layout``; 0 where a config has no such key): episode ``i`` of
    an evaluation is reset from seed ``EVAL_SEED_BASE + first_layout + i``."""
    return int(cfg.eval.get("first_layout") or 0)


def _build_worker(worker_transforms: WorkerTransforms, camera_size: int, cfg: DictConfig, evaluation: bool, worker: int):
    """Env worker ``worker``'s stack, in its own process: its ManiSkillEnv, its VLA, the method's worker transforms."""
    torch.set_num_threads(int(cfg.threads))
    import_user_modules(cfg)  # a spawned worker: the user's tasks register here too
    vla = make_vla(cfg, int(cfg.seed))
    base = make_base_env(cfg, worker=worker, image_size=camera_size, vla=vla)
    return TransformedEnv(base, Compose(*worker_transforms(cfg, base, vla, evaluation)))


def network_kwargs(cfg: DictConfig, base: ManiSkillEnv) -> dict:
    """The encoder/MLP settings every learner's networks take (paper keys ``sac.*``, ``outer_policy.*``)."""
    op, sac = cfg.outer_policy, cfg.sac
    pixels = op.obs == "pixels"
    return dict(
        obs=op.obs,
        num_objects=None if pixels else len(base.object_names) or base.observation_spec[OBJECTS_KEY].shape[-2],
        image_size=int(op.image_resolution[0]),
        hidden_dims=list(sac.hidden_dims),
        cnn_features=list(sac.cnn_features),
        cnn_strides=list(sac.cnn_strides),
        cnn_padding=str(sac.cnn_padding),
        cnn_latent_dim=int(sac.cnn_latent_dim),
        state_dim=int(op.state_dim),
        layer_norm=bool(sac.layer_norm),
        dropout=float(sac.dropout_rate),
        state_features=str(op.state_features),
    )


def each_task(cfg: DictConfig, run_task: Callable, command: str, method: str, keys: tuple, *, at: int, **extra) -> dict:
    """``task=all`` (or a list): ``run_task(task, cfg, out / task)`` for each, one directory per task, and
    ``out/summary.json`` with their mean success rate (its ``evals`` entry at episode ``at``) and ``keys`` of each."""
    from ..envs.tasks import selected_tasks
    from ..utils.outputs import write_summary

    out, n = Path(cfg.out), int(cfg.eval.num_evaluations)
    per_task = {t: run_task(t, cfg, out / t) for t in selected_tasks(cfg.task)}
    mean = float(np.mean([s["final_success_rate"] for s in per_task.values()]))
    summary = {
        "command": command,
        "task": cfg.task if isinstance(cfg.task, str) else list(per_task),
        "method": method,
        "seed": int(cfg.seed),
        "episodes": n * len(per_task),
        "evals": [{"episode": at, "success_rate": mean, "num_evaluations": n * len(per_task)}],
        "final_success_rate": mean,
        **extra,
        "per_task": {t: {k: s[k] for k in keys} for t, s in per_task.items()},
    }
    write_summary(out, summary)
    return summary


# ---------------------------------------------------------------------------------------- perception
def observation(cfg: DictConfig) -> str:
    """``env.observation``: ``state`` (the simulator's object rows leave the env) or ``camera`` (the firewall)."""
    return str(cfg.env.get("observation", "state"))


def vla_perceives(cfg: DictConfig) -> bool:
    """Whether the VLA reads perceived rows (``perception.vla``; null: under ``env.observation=camera``)."""
    v = (cfg.get("perception") or {}).get("vla")
    return observation(cfg) == "camera" if v is None else bool(v)


def perceives(cfg: DictConfig) -> bool:
    """Whether a part of the run reads perceived rows (the VLA, or the Q-function with ``outer_policy.obs=perceived``)."""
    return observation(cfg) == "camera" or vla_perceives(cfg) or cfg.get("outer_policy", {}).get("obs") == "perceived"


def vla_objects_key(cfg: DictConfig):
    """Where the VLA (and Residual RL's proposal) reads object rows."""
    return PERCEIVED_KEY if vla_perceives(cfg) else OBJECTS_KEY


def scene_objects_key(cfg: DictConfig):
    """The object rows of the scene a VLM is given (SARL's prompt space, ICL-VLM): perceived under the firewall."""
    return PERCEIVED_KEY if observation(cfg) == "camera" else OBJECTS_KEY


def perception_transforms(cfg: DictConfig, base: ManiSkillEnv, task: str | None = None) -> list:
    """``[PerceptionTransform]`` when a part reads perceived rows (it goes first, on the ManiSkillEnv), else ``[]``.
    A frame per decision (``perception.every=decision``) or per VLA query (``query``)."""
    if not perceives(cfg):
        return []
    from ..transforms.perception import PerceptionTransform

    specs = base.declared_objects
    if not specs:
        raise ConfigError(
            f"env.observation=camera / perception is not allowed for task={base.env_id}: perception looks for the "
            "objects a task declares (OBJECTS on its class), and this one declares none"
        )
    p = cfg.get("perception") or {}
    task = task or cfg.task
    every = high_level_step(cfg, task) if p.get("every", "decision") == "decision" else int(cfg.outer_policy.policy_chunk_size)
    retry = int(cfg.outer_policy.policy_chunk_size)
    return [PerceptionTransform(specs, every, retry=retry, camera=base.camera, calibration=base.calibration(base.camera))]


def scene_camera_size(cfg: DictConfig, size: int) -> int:
    """The scene camera's side: ``perception.image_size`` while perceiving (one camera: a VLM that reads
    images must read it at that size), else ``size``."""
    if not perceives(cfg):
        return int(size)
    side = int((cfg.get("perception") or {}).get("image_size", 256))
    from ..factories import vlm_image_size

    vlm = vlm_image_size(cfg) if "vlm" in cfg else None
    if vlm is not None and vlm != side:
        raise ConfigError(
            f"vlm.image_resolution={[vlm, vlm]} is not allowed with perception.image_size={side}: both read the one scene camera"
        )
    return side


def perception_cost(env, decisions: int | None = None) -> dict | None:
    """What perceiving cost in ``env`` (the in-process stack; worker processes keep their own count):
    frames, seconds rendering and perceiving, frames per decision; None when nothing perceives here."""
    from ..transforms.perception import PerceptionTransform

    found, node = [], env
    while isinstance(node, TransformedEnv):  # not into a ParallelEnv: its workers' stacks are theirs
        tr = node.transform
        found += [t for t in (list(tr.transforms) if hasattr(tr, "transforms") else [tr]) if isinstance(t, PerceptionTransform)]
        node = node.base_env
    if not found:
        return None
    p = found[0]
    return {
        "frames": p.frames,
        "render_s": round(p.render_s, 2),
        "perceive_s": round(p.perceive_s, 2),
        "frames_per_decision": None if not decisions else round(p.frames / decisions, 3),
    }
