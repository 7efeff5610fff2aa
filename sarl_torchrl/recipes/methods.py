"""`sarl train method=<m>`: one entry point for every method of the comparison.

``sarl`` (:mod:`.sarl`), ``dsrl`` and ``residual`` (:mod:`.steering`) learn;
``icl_vlm`` and ``zero_shot`` (:mod:`.icl_vlm`) only evaluate. Each method's defaults are in
``configs/method/<m>.yaml`` (the paper's per-method tables, adapted to our horizons).
"""

from __future__ import annotations

from pathlib import Path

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
    from ..utils.run_dir import MANIFEST, RunLock, holds_run, open_run

    out = Path(cfg.out)
    with RunLock(out):
        fresh = not holds_run(out)
        manifest = open_run(out, cfg, "train", resume=bool(cfg.resume))
        try:
            job = make_run(cfg)
        except BaseException:
            if fresh and holds_run(out) == [MANIFEST]:
                (out / MANIFEST).unlink()  # a run that could not even start leaves the directory free
            raise
        return job.train(manifest) if hasattr(job, "train") else job.run()
