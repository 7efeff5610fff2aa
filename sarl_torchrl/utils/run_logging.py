"""A training run's logs and curve: TorchRL's CSV logger (plus wandb offline) and ``curve.png``.

A resumed run continues both logs: the CSV files drop the rows logged after the checkpoint (the
resumed run logs those episodes again) and wandb reopens the run id kept in ``run.json``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .run_dir import atomic_write_text


class RunLogger:
    """TorchRL's CSV logger, plus wandb (offline) when asked; a resumed run continues both.

    On resume the CSV files drop the rows logged after the checkpoint (the resumed run logs those
    episodes again), and wandb reopens the run id kept in ``run.json``.
    """

    def __init__(
        self, out: Path, use_wandb: bool, project: str, name: str, config: dict, run_id: str, last_step: int | None = None
    ):
        from torchrl.record.loggers.csv import CSVLogger

        log_dir = out / "logs"
        if last_step is not None:
            trim_csv_logs(log_dir, last_step)
        self.loggers = [CSVLogger(exp_name=name, log_dir=str(log_dir))]
        if use_wandb:
            os.environ.setdefault("WANDB_MODE", "offline")
            os.environ.setdefault("WANDB_SILENT", "true")
            from torchrl.record.loggers.wandb import WandbLogger

            (out / "wandb").mkdir(parents=True, exist_ok=True)
            wl = WandbLogger(exp_name=name, offline=True, save_dir=str(out), project=project, id=run_id, resume="allow")
            wl.log_hparams(config)
            self.loggers.append(wl)

    def log(self, scalars: dict, step: int) -> None:
        for logger in self.loggers:
            for k, v in scalars.items():
                logger.log_scalar(k, float(v), step=step)

    def close(self) -> None:
        for logger in self.loggers:
            exp = getattr(logger, "experiment", None)
            if hasattr(exp, "finish"):
                exp.finish()
            for f in getattr(exp, "files", {}).values():
                f.close()


def trim_csv_logs(log_dir: Path, last_step: int) -> None:
    """Keep only the rows of TorchRL's ``step,value`` scalar CSVs with step <= ``last_step``."""
    for path in log_dir.glob("*/scalars/**/*.csv"):
        rows = [line for line in path.read_text().splitlines() if line and int(float(line.split(",")[0])) <= last_step]
        atomic_write_text(path, "".join(r + "\n" for r in rows))


def plot_curve(path: Path, evals: list[dict], rows: list[dict], title: str, starts: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6))
    if rows:
        s = np.array([r["success"] for r in rows], dtype=float)
        w = min(10, len(s))
        ma = np.convolve(s, np.ones(w) / w, mode="valid")
        ax.plot(np.arange(w, len(s) + 1), ma, color="0.6", label=f"training episodes ({w}-ep mean)")
    if evals:
        ax.plot([e["episode"] for e in evals], [e["success_rate"] for e in evals], "o-", color="C0", label="evaluation")
    ax.axvline(starts, color="0.8", ls="--", lw=1)
    ax.set_xlabel("training episodes")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(title, fontsize=9)
    if rows or evals:
        ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
