"""Build the premise table (task x {zero-shot, prompt oracle} x {SkillVLA, FlowVLA}) from runs.

Usage: python scripts/premise_table.py DIR [COMPARE_DIR]  -- DIR holds <method>-<vla>/summary.json
from `sarl eval task=all` (see `make premise`); writes DIR/premise.md and DIR/premise.json.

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

COLUMNS = [("zero_shot", "skill"), ("zero_shot", "flow"), ("prompt_oracle", "skill"), ("prompt_oracle", "flow")]
HEAD = {"zero_shot": "zero-shot", "prompt_oracle": "prompt oracle", "skill": "SkillVLA", "flow": "FlowVLA"}


def same_layouts_check(root: Path, grid: Path) -> list[str]:
    """Lines comparing the premise's zero-shot (FlowVLA) with the grid's on the same layouts."""
    lines = ["", f"Zero-shot is one number: FlowVLA zero-shot here, on the grid's layouts, against `{grid}`:", "",
             "| task | here (first n layouts) | the grid's zero-shot seeds | n | same |", "|---|---|---|---|---|"]
    for task_dir in sorted((root / "zero_shot-flow").iterdir()):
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
        lines.append(f"| `{task_dir.name}` | {here:.0%} | {', '.join(f'{r:.0%}' for r in rates)} | {n} | {'yes' if same else 'NO'} |")
    if len(lines) == 5:
        lines.append(f"| (none: `{grid}` holds no zero-shot run of these task ids yet) | | | | |")
    return lines


def main(root: Path, grid: Path | None = None) -> str:
    runs = {}
    for method, vla in COLUMNS:
        path = root / f"{method}-{vla}" / "summary.json"
        if path.exists():
            runs[(method, vla)] = json.loads(path.read_text())
    if not runs:
        raise SystemExit(f"no runs under {root}")
    tasks = list(next(iter(runs.values()))["per_task"])
    n = {k: s["episodes"] // max(len(s["per_task"]), 1) for k, s in runs.items()}
    lines = ["| task | " + " | ".join(f"{HEAD[m]}, {HEAD[v]}" for m, v in COLUMNS) + " |",
             "|---|" + "---|" * len(COLUMNS)]
    table = {}
    for t in tasks:
        cells = []
        for key in COLUMNS:
            s = runs.get(key)
            rate = None if s is None else s["per_task"][t]["final_success_rate"]
            table.setdefault(t, {})[f"{key[0]}/{key[1]}"] = rate
            cells.append("–" if rate is None else f"{rate:.0%}")
        lines.append(f"| `{t}` | " + " | ".join(cells) + " |")
    eps = sorted(set(n.values()))
    lines.append("")
    lines.append(f"Success rate over {', '.join(map(str, eps))} episodes per cell (seed "
                 f"{next(iter(runs.values()))['seed']}).")
    if grid is not None:
        lines += same_layouts_check(root, grid)
    md = "\n".join(lines) + "\n"
    (root / "premise.md").write_text(md)
    (root / "premise.json").write_text(json.dumps(table, indent=2) + "\n")
    return md


if __name__ == "__main__":
    print(main(Path(sys.argv[1] if len(sys.argv) > 1 else "docs/results/premise"),
               Path(sys.argv[2]) if len(sys.argv) > 2 else None))
