"""SARL with 1 vs 2 env workers: wall time and evaluation curve per run, and both groups' curves.

Usage: python scripts/many_envs_table.py DIR -- DIR holds w<workers>-s<seed>/summary.json from
`make many-envs-results`; writes DIR/many_envs.md, DIR/many_envs.json and DIR/curves.png.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np


def main(root: Path) -> str:
    runs = [json.loads(p.read_text()) for p in sorted(root.glob("*/summary.json"))]
    runs = [r for r in runs if r.get("command") == "train"]
    if not runs:
        raise SystemExit(f"no `sarl train` runs under {root}")
    for key in ("task", "vla_checkpoint", "reward_mode"):
        if len({r[key] for r in runs}) != 1:
            raise SystemExit(f"runs under {root} differ in {key}: not one experiment")
    workers = lambda r: int(r["config"]["env"]["num_workers"])  # noqa: E731
    checkpoints = sorted({e["episode"] for r in runs for e in r["evals"]})
    lines = [
        "| env workers | seed | " + " | ".join(f"ep {c}" for c in checkpoints) + " | wall time | decisions/s |",
        "|---|---|" + "---|" * len(checkpoints) + "---|---|",
    ]
    rows = []
    for r in sorted(runs, key=lambda r: (workers(r), r["seed"])):
        curve = {e["episode"]: e["success_rate"] for e in r["evals"]}
        row = {
            "workers": workers(r),
            "seed": r["seed"],
            "curve": curve,
            "wall_time_s": r["wall_time_s"],
            "decisions": r["transitions"],
            "decisions_per_s": r["transitions"] / r["wall_time_s"],
        }
        rows.append(row)
        lines.append(
            f"| {row['workers']} | {row['seed']} | "
            + " | ".join(f"{100 * curve[c]:.0f}%" if c in curve else "–" for c in checkpoints)
            + f" | {row['wall_time_s'] / 60:.1f} min | {row['decisions_per_s']:.2f} |"
        )
    groups = {}
    for w in sorted({r["workers"] for r in rows}):
        g = [r for r in rows if r["workers"] == w]
        groups[w] = {
            "seeds": [r["seed"] for r in g],
            "mean_curve": {c: float(np.mean([r["curve"][c] for r in g if c in r["curve"]])) for c in checkpoints},
            "mean_wall_time_s": float(np.mean([r["wall_time_s"] for r in g])),
        }
        lines.append(
            f"| **{w}, mean of {len(g)}** | | "
            + " | ".join(f"{100 * groups[w]['mean_curve'][c]:.0f}%" for c in checkpoints)
            + f" | {groups[w]['mean_wall_time_s'] / 60:.1f} min | |"
        )
    text = "\n".join(lines) + "\n"
    (root / "many_envs.md").write_text(f"Made by `python scripts/many_envs_table.py {root}` ({runs[0]['task']}).\n\n" + text)
    (root / "many_envs.json").write_text(
        json.dumps(
            {
                "task": runs[0]["task"],
                "vla_checkpoint": runs[0]["vla_checkpoint"],
                "runs": rows,
                "groups": {str(k): v for k, v in groups.items()},
            },
            indent=2,
        )
        + "\n"
    )
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6))
    for r in rows:
        xs = sorted(r["curve"])
        ax.plot(
            xs,
            [r["curve"][x] for x in xs],
            "o-" if r["workers"] > 1 else ".--",
            color=f"C{r['workers'] - 1}",
            alpha=0.9 if r["workers"] > 1 else 0.6,
            label=f"{r['workers']} worker(s), seed {r['seed']}",
        )
    ax.set_xlabel("training episodes")
    ax.set_ylabel("evaluation success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(f"SARL on {runs[0]['task']}: 1 vs 2 env workers", fontsize=9)
    ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(root / "curves.png", dpi=120)
    return text


if __name__ == "__main__":
    print(main(Path(sys.argv[1])))
