"""Where many StackTower SARL runs leave the prompt oracle's plan, per decision and per layout.

`python experiments/stack_tower/stack_tower_census.py OUT.json RUN_DIR [RUN_DIR ...]` reads each run's last
evaluation (`evals.csv`, primary pass; every run is evaluated on the same layouts) and counts, over
all runs: failures per evaluation layout, and each failed episode by the first decision at which
its prompts leave the oracle's four (green on red, then blue on green), with what was sent there.
The VLA is deterministic, so an episode that sent the oracle's first k prompts is in the oracle's
state after k decisions; "oracle's four sent" failures are the VLA's. `evals.csv` has no stage
flags: a deviation is what was sent, and a deviation after a failed VLA step can be a retry.
"""

from __future__ import annotations

import json
import sys
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from stack_tower_grid_failures import ORACLE, last_evaluation  # noqa: E402  (the oracle's prompts and the last-eval reader, once)


def census(runs: list[Path]) -> dict:
    per_layout, total = Counter(), Counter()
    deviation, sent = Counter(), {k: Counter() for k in range(1, 5)}
    episodes = 0
    for run in runs:
        for r in last_evaluation(run):
            layout, ok = int(r["eval_episode"]), r["success"] == "True"
            episodes += 1
            total[layout] += 1
            if ok:
                continue
            per_layout[layout] += 1
            prompts = r["prompts"].split(" | ")
            k = next((i for i in range(4) if i >= len(prompts) or prompts[i] != ORACLE[i]), None)
            if k is None:
                deviation["oracle's four sent"] += 1
            else:
                deviation[f"decision {k + 1}"] += 1
                sent[k + 1][prompts[k] if k < len(prompts) else "(no decision left)"] += 1
    return {
        "runs": [str(r) for r in runs],
        "episodes": episodes,
        "failures": sum(per_layout.values()),
        "failures_per_layout": {str(k): f"{per_layout[k]} of {total[k]}" for k in sorted(total)},
        "first_deviation": dict(deviation),
        "sent_at_first_deviation": {str(k): dict(v.most_common()) for k, v in sent.items() if v},
    }


def main(out: str, *runs: str) -> dict:
    if not runs:
        raise SystemExit(__doc__)
    got = census([Path(r) for r in runs])
    Path(out).write_text(json.dumps(got, indent=1) + "\n")
    print(json.dumps({k: got[k] for k in ("episodes", "failures", "first_deviation")}))
    return got


if __name__ == "__main__":
    if len(sys.argv) < 3:
        raise SystemExit(__doc__)
    main(*sys.argv[1:])
