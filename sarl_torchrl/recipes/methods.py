"""`sarl train method=<m>`: one entry point for every method of the comparison.

``sarl`` (:mod:`.sarl`), ``dsrl`` and ``residual`` (:mod:`.steering`) learn;
``icl_vlm`` and ``zero_shot`` (:mod:`.icl_vlm`) only evaluate. Each method's defaults are in
``configs/method/<m>.yaml`` (the paper's per-method tables, adapted to our horizons).
"""

from __future__ import annotations

import importlib

from omegaconf import DictConfig

#: method -> the module whose ``main(cfg, manifest)`` runs it.
SCRIPTS = {"sarl": ".sarl", "dsrl": ".steering", "residual": ".steering", "icl_vlm": ".icl_vlm", "zero_shot": ".icl_vlm"}
METHODS = tuple(SCRIPTS)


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
