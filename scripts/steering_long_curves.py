"""One figure for the long PlaceCube steering runs, against FlowVLA zero-shot on the same layouts.

Usage: python scripts/steering_long_curves.py LONG_DIR ZERO_SHOT_DIR
  e.g. python scripts/steering_long_curves.py docs/results/steering_diagnostics/long docs/results/compare/SARL-PlaceCubeOnPlate-v2/zero_shot

LONG_DIR holds the runs of ``scripts/steering_long_runs.sh`` (``METHOD[-NOISE]/seedS``). Each run's own
``curve.png`` shows one run; this puts them in one panel with zero-shot's mean final evaluation (the grid's
20 layouts, which the long runs' evaluations also use) as a line, so "do they ever exceed zero-shot" is read
at a glance. Writes LONG_DIR/curves.png and LONG_DIR/curves.json (per run: evaluations, training successes
per 100 episodes, episodes so far; a run without ``summary.json`` is listed as unfinished and not drawn).
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np


def read_run(run: Path) -> dict:
    rows = list(csv.DictReader(open(run / "episodes.csv")))
    success = np.array([r["success"] in ("True", "1", "1.0") for r in rows], dtype=float)
    out = {
        "run": f"{run.parent.name}/{run.name}",
        "episodes": len(rows),
        "finished": (run / "summary.json").exists(),
        "training_successes_per_100": [int(success[i : i + 100].sum()) for i in range(0, len(success), 100)],
    }
    if out["finished"]:
        summary = json.loads((run / "summary.json").read_text())
        out["evaluations"] = {e["episode"]: e["success_rate"] for e in summary["evals"]}
        out["grad_steps"], out["wall_time_s"] = summary["grad_steps"], summary["wall_time_s"]
        out["_checkpoint"] = summary.get("vla_checkpoint")
    out["_success"] = success
    return out


def main(long_dir: str, zero_shot_dir: str) -> None:
    long_dir = Path(long_dir)
    zero_shot = [json.loads(p.read_text()) for p in sorted(Path(zero_shot_dir).glob("seed*/summary.json"))]
    if not zero_shot:
        raise SystemExit(f"no zero-shot runs (seed*/summary.json) under {zero_shot_dir}")
    zs = [z["final_success_rate"] for z in zero_shot]
    runs = [read_run(p) for p in sorted(long_dir.glob("*/seed*")) if (p / "episodes.csv").exists()]
    if not runs:
        raise SystemExit(f"no runs (METHOD/seedS/episodes.csv) under {long_dir}")
    made = {z.get("vla_checkpoint") for z in zero_shot} | {r.pop("_checkpoint") for r in runs if r["finished"]}
    if len(made) > 1:
        raise SystemExit(f"the runs and zero-shot were made with different VLA checkpoints: {sorted(map(str, made))}")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.8))
    for i, r in enumerate(x for x in runs if x["finished"]):
        s, w = r["_success"], 100
        ma = np.convolve(s, np.ones(w) / w, mode="valid")
        ax.plot(np.arange(w, len(s) + 1), ma, color=f"C{i}", alpha=0.45, lw=1, label=f"{r['run']}: training ({w}-episode mean)")
        ev = sorted(r["evaluations"].items())
        ax.plot([e for e, _ in ev], [v for _, v in ev], "o-", color=f"C{i}", ms=4, label=f"{r['run']}: evaluation (20 layouts)")
    ax.axhline(float(np.mean(zs)), color="k", ls="--", lw=1, label=f"FlowVLA zero-shot ({np.mean(zs):.0%}, {len(zs)} seeds)")
    ax.set_xlabel("training episodes")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.02, 1.02)
    longest = max(r["episodes"] for r in runs if r["finished"]) if any(r["finished"] for r in runs) else 0
    ax.set_title(
        f"SARL-PlaceCubeOnPlate-v2: action-level steering, up to {longest:,} episodes (train.multi_grad_step=20)", fontsize=8
    )
    ax.legend(fontsize=6, loc="upper left")
    fig.tight_layout()
    fig.savefig(long_dir / "curves.png", dpi=120)
    plt.close(fig)
    for r in runs:
        del r["_success"]
        if not r["finished"]:  # its files are not kept until it finishes: only say how far it is
            del r["training_successes_per_100"]
    (long_dir / "curves.json").write_text(
        json.dumps({"zero_shot": {"mean": float(np.mean(zs)), "seeds": zs}, "runs": runs}, indent=1) + "\n"
    )
    for r in runs:
        print(
            r["run"],
            r["episodes"],
            "episodes",
            "finished" if r["finished"] else "unfinished",
            r.get("training_successes_per_100", ""),
        )


if __name__ == "__main__":
    if len(sys.argv) != 3:
        raise SystemExit(__doc__)
    main(*sys.argv[1:])
