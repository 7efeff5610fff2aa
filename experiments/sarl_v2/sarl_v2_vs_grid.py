"""One SARL variant of `experiments/sarl_v2/sarl_v2_runs.sh` against the comparison grid's SARL runs of the same seeds.

Usage: python experiments/sarl_v2/sarl_v2_vs_grid.py VARIANT_DIR GRID_DIR
  e.g. python experiments/sarl_v2/sarl_v2_vs_grid.py docs/results/sarl_v2/stage_progress/one_hot+sac.critic_reduction-mean docs/results/compare_sarl_paper_discount
  (a variant made at 1 - 1/H against the grid's SARL rows at 1 - 1/H; a variant of today's defaults: docs/results/compare)

VARIANT_DIR holds TASK/seedS/ (`sarl_v2_runs.sh`), GRID_DIR TASK/sarl/seedS/ (`sarl compare`). Per task, for
the seeds the variant has: evaluation success at each evaluation (mean, and per seed at the last), the grid's
same seeds, the grid's full mean, and training successes over all episodes. The variant's seeds the grid lacks
are shown apart (never in the same-seed comparison); a task with no seed in common, or runs of another VLA
checkpoint, stop the script rather than mix. Each same-seed pair's manifests (`run.json`) are compared: the
keys they differ in are the table's last column, and a pair with no difference (the grid already runs the
variant's settings) or seeds that differ from the grid in different keys stop the script too.
Writes VARIANT_DIR/vs_grid.md and vs_grid.json.
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np

from sarl_torchrl.grid.compare import run_dir
from sarl_torchrl.utils.run_dir import MANIFEST, differing_keys, read_json


def run(d: Path) -> dict:
    s = json.loads((d / "summary.json").read_text())
    with (d / "episodes.csv").open() as f:
        train = [r["success"] == "True" for r in csv.DictReader(f)]
    return {
        "evals": {e["episode"]: e["success_rate"] for e in s["evals"]},
        "train_successes": sum(train),
        "train_episodes": len(train),
        "vla": s.get("vla_checkpoint"),
    }


def differs_in(mine: Path, theirs: Path) -> list[str] | None:
    """Config keys whose values differ between a variant run and the grid's (None: a run has no manifest)."""
    if not (mine / MANIFEST).exists() or not (theirs / MANIFEST).exists():
        return None
    return differing_keys(read_json(theirs / MANIFEST), read_json(mine / MANIFEST))


def block(runs: list[dict]) -> dict:
    eps = sorted(set.intersection(*[set(r["evals"]) for r in runs]))
    return {
        "mean": {e: float(np.mean([r["evals"][e] for r in runs])) for e in eps},
        "per_seed_last": [r["evals"][eps[-1]] for r in runs],
        "train_successes": sum(r["train_successes"] for r in runs),
        "train_episodes": sum(r["train_episodes"] for r in runs),
    }


def fmt(b: dict) -> str:
    return (
        " / ".join(f"{100 * v:.0f}" for v in b["mean"].values())
        + "% ("
        + ", ".join(f"{100 * v:.0f}" for v in b["per_seed_last"])
        + ")"
    )


def main(variant: Path, grid: Path) -> str:
    rows, table = [], {}
    for task_dir in sorted(p for p in variant.iterdir() if p.is_dir()):
        seeds = sorted(int(p.parent.name.removeprefix("seed")) for p in task_dir.glob("seed*/summary.json"))
        if not seeds:
            continue
        grid_runs = {
            int(p.parent.name.removeprefix("seed")): run(p.parent)
            for p in sorted(run_dir(grid, task_dir.name, "sarl", 0).parent.glob("seed*/summary.json"))
        }
        extra = [s for s in seeds if s not in grid_runs]
        seeds = [s for s in seeds if s in grid_runs]
        if not seeds:
            raise SystemExit(f"the grid has no run for {[str(run_dir(grid, task_dir.name, 'sarl', s)) for s in extra]}")
        mine, others = [run(task_dir / f"seed{s}") for s in seeds], [run(task_dir / f"seed{s}") for s in extra]
        theirs, everyone = [grid_runs[s] for s in seeds], list(grid_runs.values())
        if len({r["vla"] for r in mine + others + everyone}) > 1:
            raise SystemExit(f"{task_dir.name}: runs of different VLA checkpoints")
        diffs = {s: differs_in(task_dir / f"seed{s}", run_dir(grid, task_dir.name, "sarl", s)) for s in seeds}
        known = {s: d for s, d in diffs.items() if d is not None}
        if any(not d for d in known.values()):
            raise SystemExit(
                f"{task_dir.name}: seed(s) {[s for s, d in known.items() if not d]} have the grid's own "
                "settings: this grid is not the baseline of that variant"
            )
        if len({tuple(d) for d in known.values()}) > 1:
            raise SystemExit(f"{task_dir.name}: the seeds differ from the grid in different keys: {known}")
        keys = next(iter(known.values())) if known else None
        t = {
            "vla": mine[0]["vla"],
            "seeds": seeds,
            "variant": block(mine),
            "grid_same_seeds": block(theirs),
            "grid_all_seeds": block(everyone),
            "variant_seeds_the_grid_lacks": extra,
            "variant_other_seeds": block(others) if others else None,
            "differs_from_grid_in": keys,
        }
        table[task_dir.name] = t
        apart = f"{', '.join(map(str, extra))}: {fmt(t['variant_other_seeds'])}" if others else "—"
        rows.append(
            f"| {task_dir.name} | {', '.join(map(str, seeds))} | {fmt(t['variant'])} | {fmt(t['grid_same_seeds'])} | "
            f"{fmt(t['grid_all_seeds'])} | {t['variant']['train_successes']} / {t['grid_same_seeds']['train_successes']}"
            f" of {t['variant']['train_episodes']} | {apart} | {', '.join(keys) if keys else 'no manifest'} |"
        )
    eps = next(iter(table.values()))["variant"]["mean"].keys() if table else []
    at = " / ".join(map(str, eps))
    md = "\n".join(
        [
            f"`python experiments/sarl_v2/sarl_v2_vs_grid.py {variant} {grid}`: success on the 20 evaluation layouts at {at} episodes "
            f"(mean over the seeds; at the last evaluation per seed), the variant against the grid's SARL runs "
            f"(VLA checkpoint `{next(iter(table.values()))['vla'] if table else None}`).",
            "",
            f"| task | seeds | {variant.name} | grid, same seeds | grid, all seeds | training successes, variant / grid (same seeds) "
            f"| variant, seeds the grid lacks | differs from the grid in |",
            "|---|---|---|---|---|---|---|---|",
            *rows,
            "",
        ]
    )
    (variant / "vs_grid.md").write_text(md)
    (variant / "vs_grid.json").write_text(json.dumps({"variant": str(variant), "grid": str(grid), "tasks": table}, indent=1))
    return md


if __name__ == "__main__":
    if len(sys.argv) != 3:
        raise SystemExit(__doc__)
    print(main(Path(sys.argv[1]), Path(sys.argv[2])))
