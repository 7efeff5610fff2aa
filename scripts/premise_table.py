"""Build the premise table (task x {zero-shot, prompt oracle} x {SkillVLA, FlowVLA}) from runs.

Usage: python scripts/premise_table.py DIR  -- DIR holds <method>-<vla>/summary.json from
`sarl eval task=all` (see `make premise`); writes DIR/premise.md and DIR/premise.json.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

COLUMNS = [("zero_shot", "skill"), ("zero_shot", "flow"), ("prompt_oracle", "skill"), ("prompt_oracle", "flow")]
HEAD = {"zero_shot": "zero-shot", "prompt_oracle": "prompt oracle", "skill": "SkillVLA", "flow": "FlowVLA"}


def main(root: Path) -> str:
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
    md = "\n".join(lines) + "\n"
    (root / "premise.md").write_text(md)
    (root / "premise.json").write_text(json.dumps(table, indent=2) + "\n")
    return md


if __name__ == "__main__":
    print(main(Path(sys.argv[1] if len(sys.argv) > 1 else "docs/results/premise")))
