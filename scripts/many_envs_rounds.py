"""SARL with 1 vs 2 env workers, per *decision round* instead of per episode.

With W workers in lockstep, the learner updates once per round of W decisions, so W episodes
share each policy; after ``learning_starts`` random episodes, episode ``s + W r`` ends at the
same number of policy updates ``r`` as episode ``s + r`` with one worker. This script puts both
groups on that axis: evaluation success at matched rounds and training success per window of
rounds.

Usage: python scripts/many_envs_rounds.py DIR ROUNDS_DIR -- DIR holds the 100-episode runs
w<workers>-s<seed> of `make many-envs-results`, ROUNDS_DIR the 2-worker runs continued to 125
episodes (`make many-envs-rounds`); writes ROUNDS_DIR/rounds.md, rounds.json and rounds.png.
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np


def _load(d: Path) -> dict:
    s = json.loads((d / "summary.json").read_text())
    rows = list(csv.DictReader((d / "episodes.csv").open()))
    return {
        "seed": s["seed"],
        "workers": int(s["config"]["env"]["num_workers"]),
        "starts": int(s["config"]["train"]["learning_starts"]),
        "evals": {e["episode"]: e["success_rate"] for e in s["evals"]},
        "success": [r["success"] == "True" for r in rows],
        "task": s["task"],
        "vla_checkpoint": s["vla_checkpoint"],
    }


def main(root: Path, rounds_dir: Path) -> str:
    runs = {}
    for d in sorted(root.glob("w*-s*")) + sorted(rounds_dir.glob("w*-s*")):
        r = _load(d)
        runs[(r["workers"], r["seed"])] = r  # the longer (rounds) run of a seed replaces the 100-episode one
    if len({(r["task"], r["vla_checkpoint"], r["starts"]) for r in runs.values()}) != 1:
        raise SystemExit("runs differ in task, VLA checkpoint or learning_starts: not one experiment")
    starts = next(iter(runs.values()))["starts"]
    one = [r for (w, _), r in sorted(runs.items()) if w == 1]
    two = [r for (w, _), r in sorted(runs.items()) if w == 2]
    lines = [
        "| policy rounds after learning starts | 1 worker: episode, success (seeds) | 2 workers: episode, success (seeds) |",
        "|---|---|---|",
    ]
    table = []
    for rnd in (25, 50, 75):
        e1, e2 = starts + rnd, starts + 2 * rnd
        a = [r["evals"][e1] for r in one if e1 in r["evals"]]
        b = [r["evals"][e2] for r in two if e2 in r["evals"]]
        table.append({"rounds": rnd, "episode_1w": e1, "episode_2w": e2, "success_1w": a, "success_2w": b})
        cell = lambda e, v: f"ep {e}: {100 * np.mean(v):.0f}% ({', '.join(f'{100 * x:.0f}' for x in v)})" if v else f"ep {e}: –"  # noqa: E731
        lines.append(f"| {rnd} | {cell(e1, a)} | {cell(e2, b)} |")
    lines += [
        "",
        "Training episodes' success per window of policy rounds (mean over seeds, per-seed in brackets):",
        "",
        "| policy rounds | 1 worker | 2 workers |",
        "|---|---|---|",
    ]
    windows = []
    for lo, hi in ((1, 12), (13, 25), (26, 37), (38, 50)):
        per = {}
        for w, group in ((1, one), (2, two)):
            vals = []
            for r in group:
                eps = [starts + w * (k - 1) + j for k in range(lo, hi + 1) for j in range(1, w + 1)]
                eps = [e for e in eps if e <= len(r["success"])]
                if eps and max(eps) - min(eps) + 1 >= w * (hi - lo + 1):
                    vals.append(float(np.mean([r["success"][e - 1] for e in eps])))
            per[w] = vals
        windows.append({"rounds": [lo, hi], "train_success_1w": per[1], "train_success_2w": per[2]})
        cell = lambda v: f"{100 * np.mean(v):.0f}% ({', '.join(f'{100 * x:.0f}' for x in v)})" if v else "–"  # noqa: E731
        lines.append(f"| {lo}–{hi} | {cell(per[1])} | {cell(per[2])} |")
    text = "\n".join(lines) + "\n"
    rounds_dir.mkdir(parents=True, exist_ok=True)
    (rounds_dir / "rounds.md").write_text(
        f"Made by `python scripts/many_envs_rounds.py {root} {rounds_dir}` ({one[0]['task']}).\n\n" + text
    )
    (rounds_dir / "rounds.json").write_text(
        json.dumps(
            {"task": one[0]["task"], "learning_starts": starts, "evaluation": table, "training_windows": windows}, indent=2
        )
        + "\n"
    )
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4), sharey=True)
    for ax, per_round in zip(axes, (False, True)):
        for w, group in ((1, one), (2, two)):
            for r in group:
                xs = sorted(r["evals"])
                x = [(e - starts) / (w if per_round else 1) + starts for e in xs]
                ax.plot(
                    x,
                    [r["evals"][e] for e in xs],
                    ".-",
                    color=f"C{w - 1}",
                    alpha=0.6,
                    label=f"{w} worker(s)" if r is group[0] else None,
                )
        ax.set_xlabel("policy rounds + learning_starts" if per_round else "training episodes")
        ax.set_ylim(-0.02, 1.02)
        ax.legend(fontsize=7)
    axes[0].set_ylabel("evaluation success rate")
    fig.suptitle(f"SARL on {one[0]['task']}: per episode (left) and per decision round (right)", fontsize=9)
    fig.tight_layout()
    fig.savefig(rounds_dir / "rounds.png", dpi=120)
    return text


if __name__ == "__main__":
    print(main(Path(sys.argv[1]), Path(sys.argv[2])))
