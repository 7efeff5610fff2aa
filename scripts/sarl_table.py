"""Table of SARL training runs: task x success at each evaluation, mean over seeds, wall time.

Usage: python scripts/sarl_table.py DIR -- DIR holds <name>/summary.json from `sarl train`
(any depth); writes DIR/sarl.md and DIR/sarl.json and a combined DIR/curves.png.
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np


def main(root: Path) -> str:
    runs = [json.loads(p.read_text()) for p in sorted(root.rglob("summary.json"))]
    runs = [r for r in runs if r.get("command") == "train"]
    if not runs:
        raise SystemExit(f"no `sarl train` runs under {root}")
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in runs:
        groups[(r["task"], r["obs"], r["reward_mode"], r["config"]["train"]["human_demos"])].append(r)
    checkpoints = sorted({e["episode"] for r in runs for e in r["evals"]})
    lines = [
        "| task | Q input | reward | demos | seeds | "
        + " | ".join(f"ep {c}" for c in checkpoints)
        + " | oracle prompt in candidates | VLM calls in TD | wall time / run |",
        "|---|---|---|---|---|" + "---|" * len(checkpoints) + "---|---|---|",
    ]
    table = []
    for (task, obs, reward, demos), rs in sorted(groups.items()):
        cells, entry = (
            [],
            {
                "task": task,
                "obs": obs,
                "reward_mode": reward,
                "human_demos": demos,
                "seeds": [r["seed"] for r in rs],
                "success": {},
            },
        )
        for c in checkpoints:
            vals = [e["success_rate"] for r in rs for e in r["evals"] if e["episode"] == c]
            if len(vals) == len(rs):
                entry["success"][c] = {"mean": float(np.mean(vals)), "per_seed": vals}
                cells.append(f"{100 * np.mean(vals):.0f}% ({', '.join(f'{100 * v:.0f}' for v in vals)})")
            else:
                cells.append("–")
        diag = [r["candidate_diagnostic"]["oracle_prompt_in_candidates"] for r in rs if r.get("candidate_diagnostic")]
        td_calls = sum(r["vlm_calls"]["in_td_updates"] for r in rs)
        wall = [r["wall_time_s"] for r in rs]
        entry.update(candidate_hit_rate=float(np.mean(diag)) if diag else None, vlm_calls_in_td=td_calls, wall_time_s=wall)
        table.append(entry)
        lines.append(
            f"| `{task}` | {obs} | {reward} | {demos} | {len(rs)} | "
            + " | ".join(cells)
            + f" | {100 * np.mean(diag):.0f}% | {td_calls} | {np.mean(wall) / 60:.1f} min |"
        )
    md = (
        "\n".join(lines)
        + "\n\nSuccess = evaluation success rate after that many training episodes, mean over seeds (per seed in brackets).\n"
    )
    (root / "sarl.md").write_text(md)
    (root / "sarl.json").write_text(json.dumps(table, indent=2) + "\n")
    _plot(root / "curves.png", groups)
    return md


def _plot(path: Path, groups) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4))
    for i, ((task, obs, _reward, _demos), rs) in enumerate(sorted(groups.items())):
        eps = sorted({e["episode"] for r in rs for e in r["evals"]})
        mean = [np.mean([e["success_rate"] for r in rs for e in r["evals"] if e["episode"] == c]) for c in eps]
        ax.plot(
            eps, mean, "o-", color=f"C{i}", label=f"{task.removeprefix('SARL-').removesuffix('-v1')} ({obs}, {len(rs)} seeds)"
        )
        for r in rs:
            ax.plot([e["episode"] for e in r["evals"]], [e["success_rate"] for e in r["evals"]], color=f"C{i}", alpha=0.25, lw=1)
    ax.set_xlabel("training episodes")
    ax.set_ylabel("eval success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    print(main(Path(sys.argv[1] if len(sys.argv) > 1 else "docs/results/sarl")))
