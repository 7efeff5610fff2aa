"""`sarl train method=<m>`: one entry point for every method of the comparison.

``sarl`` (:mod:`.sarl`), ``dsrl`` and ``residual`` (:mod:`.steering`) learn;
``icl_vlm`` and ``zero_shot`` (:mod:`.icl_vlm`) only evaluate. Each method's defaults are in
``configs/method/<m>.yaml`` (the paper's per-method tables, adapted to our horizons).
"""

from __future__ import annotations

from omegaconf import DictConfig

METHODS = ("sarl", "dsrl", "residual", "icl_vlm", "zero_shot")


def make_run(cfg: DictConfig):
    if cfg.method == "sarl":
        from .sarl import SARLRun

        return SARLRun(cfg)
    if cfg.method in ("dsrl", "residual"):
        from .steering import SteeringRun

        return SteeringRun(cfg)
    if cfg.method in ("icl_vlm", "zero_shot"):
        from .icl_vlm import PromptingRun

        return PromptingRun(cfg)
    raise ValueError(f"unknown method {cfg.method!r}; choose one of {METHODS}")


def run(cfg: DictConfig) -> dict:
    """What the CLI calls for ``sarl train``: one writer per run directory, never an overwrite."""
    from ..utils.run_dir import claimed_run

    with claimed_run(cfg.out, cfg, "train", resume=bool(cfg.resume)) as manifest:
        job = make_run(cfg)
        return job.train(manifest) if hasattr(job, "train") else job.run()
