"""Build the premise table (task x {zero-shot, prompt oracle} x {SkillVLA, FlowVLA}) from runs.

Usage: python scripts/premise_table.py DIR [COMPARE_DIR]  -- DIR holds <method>-<vla>/<task>/summary.json,
one `sarl eval` run per cell (see `make premise`); writes DIR/premise.md and DIR/premise.json.

With COMPARE_DIR (a `sarl compare` grid), the table also checks that zero-shot is one number:
per task, FlowVLA zero-shot on the premise's first n layouts (n = the grid's
``eval.num_evaluations``; both use the evaluation layouts ``EVAL_SEED_BASE + i``) against the
grid's zero-shot rows of the same VLA checkpoint.
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

from sarl_torchrl.envs.tasks import TASKS

COLUMNS = [("zero_shot", "skill"), ("zero_shot", "flow"), ("prompt_oracle", "skill"), ("prompt_oracle", "flow")]
HEAD = {"zero_shot": "zero-shot", "prompt_oracle": "prompt oracle", "skill": "SkillVLA", "flow": "FlowVLA"}


def same_layouts_check(root: Path, grid: Path) -> list[str]:
    """Lines comparing the premise's zero-shot (FlowVLA) with the grid's on the same layouts."""
    lines = [
        "",
        f"Zero-shot is one number: FlowVLA zero-shot here, on the grid's layouts, against `{grid}`:",
        "",
        "| task | here (first n layouts) | the grid's zero-shot seeds | n | same |",
        "|---|---|---|---|---|",
    ]
    for task_dir in [root / "zero_shot-flow" / t for t in TASKS]:
        mine = task_dir / "summary.json"
        theirs = sorted((grid / task_dir.name / "zero_shot").glob("seed*/summary.json"))
        if not mine.exists() or not theirs:
            continue
        me = json.loads(mine.read_text())
        runs = [json.loads(t.read_text()) for t in theirs]
        runs = [r for r in runs if r.get("vla_checkpoint") == me.get("vla_checkpoint")]
        if not runs:
            lines.append(f"| `{task_dir.name}` | – | other VLA checkpoint | – | – |")
            continue
        n = int(runs[0]["config"]["eval"]["num_evaluations"])
        rows = list(csv.DictReader((task_dir / "episodes.csv").open()))[:n]
        here = sum(r["success"] == "True" for r in rows) / len(rows)
        rates = [float(r["final_success_rate"]) for r in runs]
        same = all(abs(r - here) < 1e-9 for r in rates)
        lines.append(
            f"| `{task_dir.name}` | {here:.0%} | {', '.join(f'{r:.0%}' for r in rates)} | {n} | {'yes' if same else 'NO'} |"
        )
    if len(lines) == 5:
        lines.append(f"| (none: `{grid}` holds no zero-shot run of these task ids yet) | | | | |")
    return lines


def main(root: Path, grid: Path | None = None) -> str:
    # One run per cell: DIR/<method>-<vla>/<task>/summary.json (a `sarl eval task=all` run leaves
    # the same per-task layout), read for the registered task ids only, so a task whose version
    # changed is re-run alone and an old version's directory is never read.
    runs: dict[tuple[str, str], dict[str, dict]] = {}
    for method, vla in COLUMNS:
        for t in TASKS:
            path = root / f"{method}-{vla}" / t / "summary.json"
            if path.exists():
                runs.setdefault((method, vla), {})[t] = json.loads(path.read_text())
    if not runs:
        raise SystemExit(f"no runs under {root}")
    for (method, vla), per in runs.items():
        ckpts = {s.get("vla_checkpoint") for s in per.values()}
        if len(ckpts) > 1:
            raise SystemExit(f"{method}-{vla}: the cells were made with different {vla} checkpoints {sorted(map(str, ckpts))}")
    tasks = [t for t in TASKS if any(t in per for per in runs.values())]
    n = {(k, t): s["episodes"] for k, per in runs.items() for t, s in per.items()}
    seeds = sorted({s["seed"] for per in runs.values() for s in per.values()})
    lines = ["| task | " + " | ".join(f"{HEAD[m]}, {HEAD[v]}" for m, v in COLUMNS) + " |", "|---|" + "---|" * len(COLUMNS)]
    table = {}
    for t in tasks:
        cells = []
        for key in COLUMNS:
            s = runs.get(key, {}).get(t)
            rate = None if s is None else s["final_success_rate"]
            table.setdefault(t, {})[f"{key[0]}/{key[1]}"] = rate
            cells.append("–" if rate is None else f"{rate:.0%}")
        lines.append(f"| `{t}` | " + " | ".join(cells) + " |")
    eps = sorted(set(n.values()))
    lines.append("")
    lines.append(f"Success rate over {', '.join(map(str, eps))} episodes per cell (seed {', '.join(map(str, seeds))}).")
    if grid is not None:
        lines += same_layouts_check(root, grid)
    md = "\n".join(lines) + "\n"
    (root / "premise.md").write_text(md)
    (root / "premise.json").write_text(json.dumps(table, indent=2) + "\n")
    return md


if __name__ == "__main__":
    print(
        main(Path(sys.argv[1] if len(sys.argv) > 1 else "docs/results/premise"), Path(sys.argv[2]) if len(sys.argv) > 2 else None)
    )
