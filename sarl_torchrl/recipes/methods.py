"""`sarl train method=<m>`: one entry point for every method of the comparison.

``sarl`` (:mod:`.sarl`), ``dsrl`` and ``residual`` (:mod:`.steering`) learn;
``icl_vlm`` and ``zero_shot`` (:mod:`.icl_vlm`) only evaluate. Each method's defaults are in
``configs/method/<m>.yaml`` (the paper's per-method tables, adapted to our horizons).
"""

from __future__ import annotations

import importlib
from pathlib import Path

from omegaconf import DictConfig

#: method -> the module whose ``main(cfg, manifest)`` runs it.
SCRIPTS = {"sarl": ".sarl", "dsrl": ".steering", "residual": ".steering", "icl_vlm": ".icl_vlm", "zero_shot": ".icl_vlm"}
METHODS = tuple(SCRIPTS)
#: The learning methods: their script's function that builds a run's parts (with ``state()`` / ``load()``).
MAKE_RUN = {"sarl": "make_sarl_run", "dsrl": "make_steering_run", "residual": "make_steering_run"}


def script(method: str):
    if method not in SCRIPTS:
        raise ValueError(f"unknown method {method!r}; choose one of {METHODS}")
    return importlib.import_module(SCRIPTS[method], __package__)


def run(cfg: DictConfig) -> dict:
    """What the CLI calls for ``sarl train``: one writer per run directory, never an overwrite."""
    from ..utils.run_dir import claimed_run

    main = script(str(cfg.method)).main  # an unknown method fails before the run directory is claimed
    with claimed_run(cfg.out, cfg, "train", resume=bool(cfg.resume)) as manifest:
        return main(cfg, manifest)


def run_config(run_dir: Path) -> DictConfig:
    """A training run's config, from its ``run.json``; the run must keep its checkpoint and have learned."""
    import json

    from omegaconf import OmegaConf

    from ..configs.checks import ConfigError
    from ..utils.run_dir import RunDirError

    run_dir = Path(run_dir)
    for p in (run_dir / "run.json", run_dir / "checkpoint" / "state.pt"):
        if not p.exists():
            raise RunDirError(f"run={run_dir}: {p.name} is missing (a training run keeps run.json and checkpoint/state.pt)")
    cfg = OmegaConf.create(json.loads((run_dir / "run.json").read_text())["config"])
    if cfg.get("method") not in MAKE_RUN:
        raise ConfigError(f"run={run_dir} is a method={cfg.get('method')} run: only {', '.join(MAKE_RUN)} runs learn a policy")
    return cfg


def rebuild(run_dir: Path, out: Path, *, buffer: bool = False) -> tuple[DictConfig, object, object]:
    """A training run rebuilt from its :func:`run_config` (writing into ``out``), its last checkpoint loaded
    (with ``weights_only``: nothing in ``run_dir`` can execute code; the replay buffer too if ``buffer``).
    Returns its config, its script's module and the run's parts."""
    from omegaconf import open_dict

    from ..utils.run_dir import load_state
    from .services import Checkpointer

    cfg = run_config(run_dir)
    with open_dict(cfg):
        cfg.out, cfg.resume, cfg.video.enabled = str(out), False, False
    mod = script(str(cfg.method))
    run = getattr(mod, MAKE_RUN[str(cfg.method)])(cfg)
    checkpointer = Checkpointer(run_dir)
    run.load(checkpointer.load(run.rb) if buffer else load_state(checkpointer.path))
    return cfg, mod, run
