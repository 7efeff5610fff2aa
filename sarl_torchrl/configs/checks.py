"""Every config value checked once, when the config is composed, before anything runs.

Hydra already refuses unknown keys and groups. These rules refuse values a run would otherwise
divide by, silently ignore or fail on hours later (``eval.eval_every=0``, an unknown task id, a
task without a decision length). Each bad input is one :class:`ConfigError` whose message names
the key and what it allows; the CLI prints it as one line and exits 2. ``RULES`` is also the
table in ``docs/configuration.md`` (:func:`markdown_table`; ``tests/test_config_checks.py`` keeps
the two equal and tries every rule's ``bad`` example).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from omegaconf import DictConfig, ListConfig, OmegaConf


class ConfigError(ValueError):
    """A config value that is not allowed; the message is one line naming the key."""


@dataclass(frozen=True)
class Rule:
    key: str
    allowed: str  # what docs/configuration.md and the error say is allowed
    ok: Callable[[Any], bool]
    bad: str  # an example override value the rule refuses (tested)
    commands: tuple[str, ...] = ("train", "eval", "oracle", "compare")


def _int(lo: int | None = None) -> Callable[[Any], bool]:
    return lambda v: isinstance(v, int) and not isinstance(v, bool) and (lo is None or v >= lo)


def _opt_int(lo: int) -> Callable[[Any], bool]:
    return lambda v: v is None or _int(lo)(v)


def _pos_float(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0


def _nonneg_float(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and v >= 0


def _one_of(*values) -> Callable[[Any], bool]:
    return lambda v: v in values


def _bool(v) -> bool:
    return isinstance(v, bool)


def _range(v) -> bool:
    return isinstance(v, (list, ListConfig)) and len(v) == 2 and all(_nonneg_float(abs(x)) for x in v) and v[0] < v[1]


def _square(v) -> bool:
    return isinstance(v, (list, ListConfig)) and len(v) == 2 and all(_int(8)(x) for x in v) and v[0] == v[1]


TRAIN = ("train",)
SERVER_FAULT_KINDS = ("timeout", "500", "429", "malformed", "empty", "huge", "not_in_cache", "injection")  # vlm/server.py
RUNS = ("train", "eval", "oracle")
RULES: tuple[Rule, ...] = (
    Rule("seed", "an integer >= 0", _int(0), "-1", RUNS),
    Rule("threads", "an integer >= 1", _int(1), "0"),
    Rule("resume", "true or false", _bool, "maybe", TRAIN),
    Rule("env.sim_backend", "cpu, gpu or auto", _one_of("cpu", "gpu", "auto"), "cuda", RUNS),
    Rule(
        "env.reward_mode",
        "sparse, stage_progress, dense, normalized_dense or operator",
        _one_of("sparse", "stage_progress", "dense", "normalized_dense", "operator"),
        "shaped",
        RUNS,
    ),
    Rule("env.stage_bonus", "a number >= 0", _nonneg_float, "-1", RUNS),
    Rule("env.num_workers", "an integer >= 1", _int(1), "0", ("train", "eval", "compare")),
    Rule("env.num_envs", "an integer >= 1", _int(1), "0", TRAIN),
    Rule("eval.num_workers", "null (env.num_workers) or an integer >= 1", _opt_int(1), "0", TRAIN),
    Rule("port", "an integer in [1, 65535]", lambda v: _int(1)(v) and v <= 65535, "70000", ("serve-vlm", "serve-vla")),
    Rule("faults.rate", "a number in [0, 1]", lambda v: _nonneg_float(v) and v <= 1, "1.5", ("serve-vlm",)),
    Rule(
        "faults.kinds",
        "a list of timeout, 500, 429, malformed, empty, huge, not_in_cache, injection",
        lambda v: isinstance(v, ListConfig) and all(str(k) in SERVER_FAULT_KINDS for k in v),
        "[slow]",
        ("serve-vlm",),
    ),
    Rule("faults.timeout_s", "a number > 0", _pos_float, "0", ("serve-vlm",)),
    Rule("train.num_episodes", "an integer >= 0", _int(0), "-5", TRAIN),
    Rule("train.learning_starts", "an integer >= 0", _int(0), "-1", TRAIN),
    Rule("train.multi_grad_step", "an integer >= 0", _int(0), "-1", TRAIN),
    Rule("train.offline_multi_grad_step", "an integer >= 0", _int(0), "1.5", TRAIN),
    Rule("train.human_demos", "an integer >= 0", _int(0), "-1", TRAIN),
    Rule(
        "train.demos",
        "null or a demo directory (demos.json + demos.safetensors)",
        lambda v: v is None or _demo_dir(v),
        "/no/such/dir",
        TRAIN,
    ),
    Rule("train.buffer_size", "an integer >= 1", _int(1), "0", TRAIN),
    Rule("train.buffer_storage", "memory or memmap", _one_of("memory", "memmap"), "disk", TRAIN),
    Rule("train.checkpoint_every", "an integer >= 1", _int(1), "0", TRAIN),
    Rule("eval.eval_every", "an integer >= 1", _int(1), "0", TRAIN),
    Rule("eval.num_evaluations", "an integer >= 1", _int(1), "0", RUNS),
    Rule("eval.first_layout", "an integer >= 0", _int(0), "-1", ("eval",)),
    Rule("eval.deterministic", "true or false", _bool, "2", TRAIN),
    Rule("eval.greedy_also", "true or false", _bool, "yes please", TRAIN),
    Rule("eval.grow_cache", "true or false", _bool, "sometimes", TRAIN),
    Rule("eval.vlm_free", "true or false", _bool, "never", TRAIN),
    Rule("outer_policy.max_candidates", "an integer >= 1", _int(1), "0", TRAIN),
    Rule("outer_policy.cache_size", "an integer >= 1", _int(1), "0", TRAIN),
    Rule("outer_policy.t_vlm", "an integer >= 1", _int(1), "0", TRAIN),
    Rule("outer_policy.high_level_step", "null (the task's own) or an integer >= 1", _opt_int(1), "0", ("train", "eval")),
    Rule("outer_policy.policy_chunk_size", "an integer >= 1", _int(1), "0", ("train", "eval")),
    Rule("sac.compile", "true or false", _bool, "fast", TRAIN),
    Rule("sac.image_shift", "an integer >= 0 (pixels of DrQ's random shift; 0 = none)", _int(0), "-2", TRAIN),
    Rule("outer_policy.obs", "state, perceived or pixels", _one_of("state", "perceived", "pixels"), "rgb", TRAIN),
    Rule("env.observation", "state or camera", _one_of("state", "camera"), "depth", RUNS),
    Rule("perception.vla", "null (when env.observation=camera), true or false", lambda v: v is None or _bool(v), "1", RUNS),
    Rule("perception.every", "decision or query", _one_of("decision", "query"), "step", RUNS),
    Rule("perception.image_size", "an integer >= 128 (perception is tuned on 256 px frames)", _int(128), "64", RUNS),
    Rule(
        "outer_policy.q_head",
        "one_hot, prompt_embedding or prompt_grounded",
        _one_of("one_hot", "prompt_embedding", "prompt_grounded"),
        "bag_of_words",
        TRAIN,
    ),
    Rule("outer_policy.time_aware", "true or false", _bool, "yes", TRAIN),
    Rule("outer_policy.state_features", "geometry, relational or raw", _one_of("geometry", "relational", "raw"), "all", TRAIN),
    Rule("outer_policy.noise_mode", "repeated or full", _one_of("repeated", "full"), "half", TRAIN),
    Rule("outer_policy.action_magnitude", "a number > 0", _pos_float, "0", TRAIN),
    Rule("outer_policy.image_resolution", "two equal integers >= 8, e.g. [64,64]", _square, "[64,32]", TRAIN),
    Rule(
        "outer_policy.camera_names", "[global] (SARL-Bench's one scene camera)", lambda v: list(v) == ["global"], "[wrist]", TRAIN
    ),
    Rule("sac.batch_size", "an integer >= 1", _int(1), "0", TRAIN),
    Rule("sac.num_qs", "an integer >= 1", _int(1), "0", TRAIN),
    Rule("sac.critic_lr", "a number > 0", _pos_float, "0", TRAIN),
    Rule("sac.actor_lr", "a number > 0", _pos_float, "-1e-4", TRAIN),
    Rule("sac.temp_lr", "a number > 0", _pos_float, "0", TRAIN),
    Rule("sac.init_temperature", "a number > 0", _pos_float, "0", TRAIN),
    Rule("sac.tau", "a number in (0, 1]", lambda v: _pos_float(v) and v <= 1, "1.5", TRAIN),
    Rule("sac.softmax_temp", "a number > 0", _pos_float, "0", TRAIN),
    Rule("sac.discount", "null (1 - 1/H) or a number in (0, 1]", lambda v: v is None or (_pos_float(v) and v <= 1), "1.2", TRAIN),
    Rule("sac.critic_reduction", "min or mean", _one_of("min", "mean"), "max", TRAIN),
    Rule("sac.backup_entropy", "true or false", _bool, "half", TRAIN),
    Rule("sac.actor_head_init", "default or orthogonal", _one_of("default", "orthogonal"), "zeros", TRAIN),
    Rule("train.warmup", "uniform, gaussian or base", _one_of("uniform", "gaussian", "base"), "normal", TRAIN),
    Rule("sac.dropout_rate", "a number in [0, 1)", lambda v: _nonneg_float(v) and v < 1, "1", TRAIN),
    Rule("sac.action_range", "[low, high] with low < high", _range, "[1,-1]", TRAIN),
    Rule("vlm.noise", "a number > 0", _pos_float, "0", TRAIN),
    Rule("video.episodes", "an integer >= 0", _int(0), "-1", RUNS),
    Rule("video.fps", "an integer >= 1", _int(1), "0", RUNS),
    Rule("jobs", "an integer >= 1", _int(1), "0", ("compare",)),
    Rule("num_episodes", "an integer >= 1", _int(1), "0", ("compare",)),
    Rule("start_until_min", "null (no limit) or a number >= 0", lambda v: v is None or _nonneg_float(v), "-1", ("compare",)),
)
#: Checks that read more than one key or the task registry (rows of the table in docs/configuration.md too).
CROSS_CHECKS = (
    ("task", "a registered env id (train); an id, a list of ids or all (eval, oracle, compare)", "SARL-NoSuchTask-v1"),
    ("outer_policy.high_level_step", "set when the task has no decision length of its own (HIGH_LEVEL_STEP on its class)", None),
    ("outer_policy.action_dim", "equal to outer_policy.cache_size for method=sarl (one-hot over the cache)", "5"),
    (
        "train.warmup",
        "uniform unless method=dsrl or residual; likewise sac.backup_entropy true and sac.actor_head_init default (SAC's settings)",
        "gaussian method=sarl",
    ),
    ("train.human_demos", "0 for method=dsrl (it cannot ingest action demos)", "1"),
    ("env.num_workers", "1 with train.human_demos > 0 and no train.demos (demos run in this process)", "2"),
    ("train.demos", "set only with method=sarl and train.human_demos > 0", "DIR train.human_demos=0"),
    (
        "env.reward_mode",
        "operator only for sarl train (a person labels its training episodes) with env.num_workers=1 and env.num_envs=1",
        "operator method=dsrl",
    ),
    ("env.num_envs", "1 unless env.sim_backend=gpu (ManiSkill's CPU sim runs one env per process)", "4"),
    ("vla", "a VLA with an initial noise (flow) for method=dsrl", "skill"),
    (
        "env.observation",
        "camera only with parts that read no simulator state: outer_policy.obs=perceived, perception.vla "
        "null or true, a VLM that reads no object rows (not vlm=scene)",
        "camera outer_policy.obs=state",
    ),
    (
        "env.robot",
        "null, sim or a config with _target_ (a Robot subclass); with env.observation=camera, env.num_envs=1, env.reward_mode "
        "sparse, stage_progress or operator; a user's robot: one env worker and no method=prompt_oracle",
        "sim env.observation=state",
    ),
)


def _get(cfg: DictConfig, key: str):
    return OmegaConf.select(cfg, key, throw_on_missing=False, default=_MISSING)


_MISSING = object()


def _show(v) -> str:
    if isinstance(v, (DictConfig, ListConfig)):
        v = OmegaConf.to_container(v)
    return (
        str(v).replace(" ", "")
        if isinstance(v, list)
        else repr(v)
        if isinstance(v, str)
        else str(v).lower()
        if isinstance(v, bool)
        else str(v)
    )


def _demo_dir(v) -> bool:
    from pathlib import Path

    p = Path(str(v))
    return (p / "demos.json").is_file() and (p / "demos.safetensors").is_file()


def registered_tasks() -> set[str]:
    from mani_skill.utils.registration import REGISTERED_ENVS

    from ..envs.maniskill import _import_tasks

    _import_tasks()
    return set(REGISTERED_ENVS)


def validate(cfg: DictConfig, command: str) -> None:
    """Raise :class:`ConfigError` for the first value that is not allowed."""
    if command == "console":  # a SARL train config under an operator: the train checks apply
        if cfg.get("method") != "sarl":
            raise ConfigError(
                f"method={cfg.get('method')} is not allowed for sarl console: it runs SARL's env stack (method=sarl)"
            )
        if not cfg.get("run"):
            if cfg.env.get("reward_mode") == "operator":
                raise ConfigError(
                    "env.reward_mode=operator is not allowed for sarl console: its own labels are the operator's "
                    "(operator reward is for a training run the console watches: sarl console run=DIR)"
                )
            if int(cfg.env.get("num_workers", 1)) != 1 or int(cfg.env.get("num_envs", 1)) != 1:
                raise ConfigError("env.num_workers and env.num_envs must be 1 for sarl console: a person steers one env")
        command = "train"
    for rule in RULES:
        if command not in rule.commands:
            continue
        v = _get(cfg, rule.key)
        if v is _MISSING:
            continue
        if isinstance(v, (DictConfig, ListConfig)) and not isinstance(v, ListConfig):
            raise ConfigError(f"{rule.key} is a group here; it must be {rule.allowed}")
        if not rule.ok(v):
            raise ConfigError(f"{rule.key}={_show(v)} is not allowed: it must be {rule.allowed}")
    if command in ("train", "eval"):
        _check_robot(cfg, command)
    if command in ("train", "eval", "oracle", "compare") and "task" in cfg:
        _check_task(cfg, command)
    if command in ("train", "eval"):
        _check_firewall(cfg, command)
    method = cfg.get("method") if command == "train" else None
    if method is not None and method not in ("dsrl", "residual"):
        for key, default in (("sac.backup_entropy", True), ("sac.actor_head_init", "default"), ("train.warmup", "uniform")):
            v = _get(cfg, key)
            if v is not _MISSING and v != default:
                raise ConfigError(
                    f"{key}={_show(v)} is not allowed with method={method}: it sets SAC's "
                    f"{key.split('.')[-1].replace('_', ' ')} (method=dsrl or residual)"
                )
    if method == "dsrl" and int(cfg.train.human_demos) > 0:
        raise ConfigError(
            "train.human_demos must be 0 for method=dsrl: DSRL learns over the VLA's noise and cannot "
            "ingest action demos (paper Section 5)"
        )
    if method is not None and int(cfg.env.get("num_envs", 1)) > 1 and cfg.env.sim_backend != "gpu":
        raise ConfigError(
            f"env.num_envs={cfg.env.num_envs} is not allowed with env.sim_backend={cfg.env.sim_backend}: "
            "ManiSkill's CPU sim runs one env per process (use env.num_workers, or env.sim_backend=gpu)"
        )
    if method is not None and int(cfg.env.get("num_envs", 1)) > 1 and int(cfg.train.get("human_demos", 0)) > 0:
        raise ConfigError("train.human_demos > 0 needs env.num_envs=1: demo episodes run one env")
    many = "env" in cfg and (int(cfg.env.get("num_envs", 1)) > 1 or int(cfg.env.get("num_workers", 1)) > 1)
    if OmegaConf.select(cfg, "env.reward_mode", default=None) == "operator" and (method != "sarl" or many):
        where = f"sarl {command}" if method is None else f"method={method}"
        raise ConfigError(
            f"env.reward_mode=operator is not allowed with {where}{', several envs' if many else ''}: a person labels "
            "SARL's training episodes, one env at a time (sarl train method=sarl, env.num_workers=1, env.num_envs=1)"
        )
    demos_file = cfg.train.get("demos") if method is not None else None
    if demos_file and (method != "sarl" or int(cfg.train.get("human_demos", 0)) < 1):
        raise ConfigError(
            f"train.demos={demos_file} is not allowed with method={method}, train.human_demos={cfg.train.get('human_demos', 0)}: "
            "it seeds SARL's cache and buffer with train.human_demos > 0 of its episodes"
        )
    if (
        method is not None
        and int(cfg.train.get("human_demos", 0)) > 0
        and not demos_file
        and int(cfg.env.get("num_workers", 1)) > 1
    ):
        raise ConfigError(
            f"env.num_workers={cfg.env.num_workers} is not allowed with train.human_demos="
            f"{cfg.train.human_demos}: demo episodes run in the learner's process (use env.num_workers=1)"
        )
    if method == "dsrl" and cfg.vla.get("name") == "skill":
        raise ConfigError("vla=skill is not allowed for method=dsrl: SkillVLA has no initial noise to steer (use vla=flow)")
    sac = cfg.get("sac") if method is not None else None
    pixel_q = method == "sarl" and cfg.outer_policy.obs == "pixels"
    for key, what in (
        ("image_shift", "shifts the semantic Q-function's images"),
        ("compile", "compiles the semantic Q-function's conv trunk"),
    ):
        if sac is not None and sac.get(key) and not pixel_q:
            raise ConfigError(
                f"sac.{key}={_show(cfg.sac[key])} is not allowed with method={method}, outer_policy.obs={cfg.outer_policy.obs}: "
                f"it {what} (method=sarl, outer_policy.obs=pixels)"
            )
    if method == "sarl":
        if int(cfg.outer_policy.action_dim) != int(cfg.outer_policy.cache_size):
            raise ConfigError(
                f"outer_policy.action_dim={cfg.outer_policy.action_dim} is not allowed: for method=sarl it must "
                f"equal outer_policy.cache_size={cfg.outer_policy.cache_size} (one-hot over the cache)"
            )


def _check_firewall(cfg: DictConfig, command: str) -> None:
    """``env.observation=camera``: refuse, naming it, each part that would read the simulator's object rows
    (a VLM that does is refused where it is built: ``factories.make_vlm``)."""
    camera = OmegaConf.select(cfg, "env.observation", default="state") == "camera"
    obs = OmegaConf.select(cfg, "outer_policy.obs", default=None) if command == "train" else None
    perceived_vla = OmegaConf.select(cfg, "perception.vla", default=None)
    if camera and obs == "state" and cfg.get("method") in ("sarl", "dsrl", "residual"):
        raise ConfigError(
            "outer_policy.obs=state is not allowed with env.observation=camera: it reads the simulator's object rows, "
            "which stay in the simulator; use outer_policy.obs=perceived"
        )
    if camera and perceived_vla is False:
        raise ConfigError(
            "perception.vla=false is not allowed with env.observation=camera: the VLA would read the simulator's "
            "object rows; leave it null"
        )
    perceiving = camera or obs == "perceived" or bool(perceived_vla)
    side = int(OmegaConf.select(cfg, "perception.image_size", default=256) or 256)
    q_side = int(OmegaConf.select(cfg, "outer_policy.image_resolution", default=[64, 64])[0])
    if perceiving and obs == "pixels" and side < q_side:
        raise ConfigError(
            f"perception.image_size={side} is not allowed with outer_policy.obs=pixels at outer_policy.image_resolution="
            f"{q_side}: the Q-function reads the scene camera's frame downsampled (make perception.image_size at least that)"
        )


def user_robot(cfg: DictConfig) -> bool:
    """Whether ``env.robot`` is a user's robot (not the sim behind the interface, not the plain sim)."""
    r = OmegaConf.select(cfg, "env.robot", default=None)
    return r is not None and r != "sim"


def _check_robot(cfg: DictConfig, command: str) -> None:
    """``env.robot``: a robot has a camera and a success detector, and is one env."""
    robot = OmegaConf.select(cfg, "env.robot", default=None)
    if robot is None:
        return
    if not (robot == "sim" or (isinstance(robot, DictConfig) and robot.get("_target_"))):
        raise ConfigError(
            f"env.robot={_show(robot)} is not allowed: it must be null, sim or a config with env.robot._target_=<module.RobotClass>"
        )
    where = "env.robot=sim" if robot == "sim" else f"env.robot._target_={robot._target_}"
    if OmegaConf.select(cfg, "env.observation", default="state") != "camera":
        raise ConfigError(
            f"env.observation={cfg.env.get('observation', 'state')} is not allowed with {where}: a robot has no simulator state (env.observation=camera)"
        )
    if cfg.env.get("reward_mode") not in ("sparse", "stage_progress", "operator"):
        raise ConfigError(
            f"env.reward_mode={cfg.env.get('reward_mode')} is not allowed with {where}: a robot's reward is its success "
            "detector's (sparse), its stage flags' (stage_progress) or a person's label (operator)"
        )
    if int(cfg.env.get("num_envs", 1)) != 1:
        raise ConfigError(f"env.num_envs={cfg.env.num_envs} is not allowed with {where}: a robot is one env")
    if robot == "sim":
        return
    workers = [int(cfg.env.get("num_workers", 1)), int(OmegaConf.select(cfg, "eval.num_workers", default=None) or 1)]
    if max(workers) != 1:
        raise ConfigError(
            f"env.num_workers / eval.num_workers={workers} is not allowed with {where}: one robot is one env worker"
        )
    if cfg.get("method") == "prompt_oracle":
        raise ConfigError(f"method=prompt_oracle is not allowed with {where}: the prompt oracle reads the simulator's plan")


def _check_task(cfg: DictConfig, command: str) -> None:
    task = cfg.task
    tasks = [task] if isinstance(task, str) else list(task)
    known = registered_tasks() | (
        {str(task)} if user_robot(cfg) and isinstance(task, str) else set()
    )  # a robot's task is its name
    for t in tasks:
        if t == "all" and command != "train" and isinstance(task, str):
            continue
        if t not in known:
            from ..envs.tasks import TASKS

            raise ConfigError(
                f"task={t} is not allowed: it must be a registered env id (SARL-Bench: {', '.join(TASKS)}"
                + ("" if command == "train" else "; or all")
                + ")"
            )
    if command in ("train", "eval") and "outer_policy" in cfg and cfg.outer_policy.get("high_level_step") is None:
        from ..envs.maniskill import task_high_level_step
        from ..envs.tasks import TASKS

        for t in list(TASKS) if tasks == ["all"] else tasks:
            if task_high_level_step(t) is None:
                raise ConfigError(
                    f"outer_policy.high_level_step=null is not allowed for task={t}: it has no decision length "
                    "of its own, so set outer_policy.high_level_step=<base steps per decision>"
                )


def markdown_table() -> str:
    """The table of checks in docs/configuration.md (one row per rule, then the cross-key checks)."""
    from . import load_config

    defaults = {c: load_config(c, []) for c in ("train", "eval", "oracle", "compare", "serve-vlm", "serve-vla")}
    lines = ["| key | commands | allowed | e.g. refused |", "|---|---|---|---|"]
    for r in RULES:
        where = [c for c in r.commands if _get(defaults[c], r.key) is not _MISSING]
        lines.append(f"| `{r.key}` | {', '.join(where)} | {r.allowed} | `{r.key}={r.bad}` |")
    for key, allowed, bad in CROSS_CHECKS:
        both = key in ("task", "outer_policy.high_level_step")
        lines.append(
            f"| `{key}` | train{', eval' if both or key in ('env.observation', 'env.robot') else ''} | {allowed} | "
            + (f"`{key}={bad}`" if bad else "`task=PickCube-v1` (no decision length of its own)")
            + " |"
        )
    return "\n".join(lines)
