"""Where a run's parts come from: the VLA, the VLM, the task's settings and the user's modules.

Everything a user brings plugs in here, with no edit to the package:

- ``env.imports=[my_pkg.tasks, ./my_task.py]``: modules (dotted names or ``.py`` paths) imported
  before any env is made, so their ``@register_env`` tasks exist, in this process and in every
  env worker process.
- ``vla._target_`` / ``vlm._target_``: the class (or factory function) a ``vla`` / ``vlm`` config
  group builds, in Hydra's ``instantiate`` convention: the group's other keys except ``name`` are
  its keyword arguments, and ``seed`` is added when it takes one. A user's own group file lives
  in their config directory, put on Hydra's search path with
  ``hydra.searchpath=[file:///abs/path/conf]`` (then ``vla=my_vla`` reads ``conf/vla/my_vla.yaml``).
- A task's own settings are attributes of its class, with defaults: ``HIGH_LEVEL_STEP`` (base
  steps per decision; ``None`` = the user must set ``outer_policy.high_level_step``; read by
  :func:`~sarl_torchrl.envs.maniskill.task_high_level_step`) and an optional
  ``prompt_oracle(self) -> list[str] | list[PromptStep]`` / ``oracle_plan(self)`` (read by
  :mod:`sarl_torchrl.envs.oracle`: the hand-written prompts or skills that solve the episode).
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import sys
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from .configs.checks import ConfigError
from .envs.maniskill import task_high_level_step
from .utils.lifecycle import track


def import_user_modules(cfg: DictConfig) -> None:
    """Import ``env.imports`` (idempotent: a module already imported is not run again)."""
    names = OmegaConf.select(cfg, "env.imports", default=None) or []
    for name in names:
        name = str(name)
        if name.endswith(".py") or "/" in name:
            path = Path(name).expanduser().resolve()
            if not path.is_file():
                raise ConfigError(f"env.imports: {name} is not a file")
            mod = f"sarl_user_{path.stem}_{abs(hash(str(path))) % 10**8}"
            if mod in sys.modules:
                continue
            spec = importlib.util.spec_from_file_location(mod, path)
            module = importlib.util.module_from_spec(spec)
            sys.modules[mod] = module
            try:
                spec.loader.exec_module(module)
            except Exception:
                del sys.modules[mod]
                raise
        else:
            try:
                importlib.import_module(name)
            except ModuleNotFoundError as err:
                raise ConfigError(f"env.imports: cannot import {name!r} ({err}); is it on PYTHONPATH?") from err


def high_level_step(cfg: DictConfig, task: str) -> int:
    """Base steps per decision: ``outer_policy.high_level_step``, else the task's own."""
    if cfg.outer_policy.high_level_step is not None:
        return int(cfg.outer_policy.high_level_step)
    hls = task_high_level_step(task)
    if hls is None:
        raise ConfigError(
            f"outer_policy.high_level_step=null is not allowed for task={task}: it has no decision length "
            "of its own (HIGH_LEVEL_STEP), so set outer_policy.high_level_step=<base steps per decision>"
        )
    return hls


def _target(group: str, cfg: DictConfig, builtin: dict[str, str]):
    """What ``cfg.<group>`` builds: ``(name, target string, the imported class or factory)``."""
    from hydra.utils import get_object

    name = cfg[group].get("name")
    target = cfg[group].get("_target_") or builtin.get(name)
    if target is None:
        raise ConfigError(
            f"{group}={name} is not allowed: it must be one of {', '.join(builtin)} or a config with "
            f"{group}._target_=<module.Class>"
        )
    try:
        return name, target, get_object(str(target))  # Hydra's locator: modules, classes, class methods
    except Exception as err:  # noqa: BLE001 - Hydra raises ImportError or its own errors
        raise ConfigError(f"{group}._target_={target} cannot be imported ({str(err).splitlines()[0]})") from err


def _build(group: str, cfg: DictConfig, seed: int, builtin: dict[str, str], base: type, defaults: dict | None = None):
    name, target, obj = _target(group, cfg, builtin)
    spec = OmegaConf.to_container(cfg[group], resolve=True)
    spec.pop("name", None)
    spec.pop("_target_", None)
    params = inspect.signature(obj).parameters
    if "seed" in params or any(p.kind is p.VAR_KEYWORD for p in params.values()):
        spec.setdefault("seed", seed)
    for k, v in (defaults or {}).items():  # run-level settings a part may take (e.g. where to record)
        if k in params and spec.get(k) is None:
            spec[k] = v
    try:
        built = obj(**spec)
    except TypeError as err:
        raise ConfigError(f"{group}._target_={target}: {err}") from err
    except ValueError as err:  # the part refuses a setting (a missing API key, an unknown file...)
        raise ConfigError(f"{group}={name or target}: {err}") from err
    if not isinstance(built, base):
        raise ConfigError(f"{group}._target_={target} built a {type(built).__name__}, not a {base.__module__}.{base.__name__}")
    return built


BUILTIN_VLAS = {"flow": "sarl_torchrl.vla.flow.FlowVLA.load", "skill": "sarl_torchrl.vla.skill.SkillVLA"}
BUILTIN_VLMS = {
    "scene": "sarl_torchrl.vlm.scripted.SceneVLM",
    "chat": "sarl_torchrl.vlm.chat.ChatVLM",
    "replay": "sarl_torchrl.vlm.replay.ReplayVLM",
}


def make_vla(cfg: DictConfig, seed: int):
    """The VLA of ``cfg.vla`` (see the module docstring).

    Built with the global random streams put back afterwards: a VLA's construction (FlowVLA
    initialises its networks before loading weights) must not move the run's streams, or the
    same run would differ with a VLA that is the same policy built another way (in-process vs
    served over openpi)."""
    from .utils.rng import capture_rng, restore_rng
    from .vla.base import VLA

    snap = capture_rng()
    try:
        return track(_build("vla", cfg, seed, BUILTIN_VLAS, VLA))  # closed by the command (utils/lifecycle.py)
    finally:
        restore_rng(snap)


def make_vlm(cfg: DictConfig, seed: int, record_to: str | Path | None = None):
    """The VLM of ``cfg.vlm`` (see the module docstring); a VLM that records its exchanges
    (``record_to``, e.g. ChatVLM) records to ``record_to`` unless ``vlm.record_to`` says where."""
    from .vlm.base import VLM

    if cfg.get("env", {}).get("observation") == "camera" and getattr(vlm_class(cfg), "reads_objects", False):
        raise ConfigError(
            f"vlm={cfg.vlm.get('name', cfg.vlm.get('_target_'))} is not allowed with env.observation=camera: "
            f"{vlm_class(cfg).__name__} reads the simulator's object rows; use vlm=image (pixels) or a served VLM"
        )
    return track(_build("vlm", cfg, seed, BUILTIN_VLMS, VLM, defaults={"record_to": record_to}))


def vlm_class(cfg: DictConfig):
    """The class ``cfg.vlm`` builds (without building it: worker processes ask what to render)."""
    obj = _target("vlm", cfg, BUILTIN_VLMS)[2]
    return obj if inspect.isclass(obj) else getattr(obj, "__self__", obj)


def vlm_image_size(cfg: DictConfig) -> int | None:
    """The square image side the VLM reads at each decision (``vlm.image_resolution``), or None
    if it reads no image (SceneVLM)."""
    if "vlm" not in cfg or not getattr(vlm_class(cfg), "needs_image", False):
        return None
    res = cfg.vlm.get("image_resolution") or [256, 256]
    if int(res[0]) != int(res[1]):
        raise ConfigError(f"vlm.image_resolution={list(res)} is not allowed: the scene camera renders square images")
    return int(res[0])


def vla_cameras(vla) -> dict[str, int | None]:
    """The cameras a VLA reads, for the env to build at their own sizes (a VLA resizes what it gets)."""
    return {c: None for c in getattr(vla, "cameras", ())}


def check_parts(vla, env) -> None:
    """Refuse, in one line, a VLA that needs observation entries the task does not have."""
    needs = getattr(vla, "needs_objects", True)
    if needs and not getattr(env, "has_objects", True):
        raise ConfigError(
            f"vla={type(vla).__name__} is not allowed for task={env.env_id}: it reads object rows "
            "(observation/objects, SARL-Bench's object_features()), which this task does not have; "
            "use a VLA that needs no object rows (needs_objects = False), or a SARL-Bench task"
        )
