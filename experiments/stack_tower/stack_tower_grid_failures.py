"""Where a grid's StackTower SARL runs lose episodes, read from their files alone (no checkpoint needed).

`python experiments/stack_tower/stack_tower_grid_failures.py docs/results/compare [OUT.json]` reads every
`SARL-StackTower-v2/sarl/seed*/` run: the last 25 training episodes' returns (stage 1 = green on
red pays 1, the tower pays 2 more under `stage_progress`) and the prompt sequences of the last
evaluation's failed episodes (`evals.csv`, primary pass), counted by pattern. `evals.csv` has no
stage flags, so a pattern says what was sent, not what the VLA did with it.
"""

from __future__ import annotations

import csv
import json
import sys
from collections import Counter
from pathlib import Path

GREEN, BLUE = "pick up the green cube", "pick up the blue cube"
ON_RED, ON_GREEN, ON_BLUE = "place it on the red cube", "place it on the green cube", "place it on the blue cube"
ORACLE = [GREEN, ON_RED, BLUE, ON_GREEN]


def failure_patterns(prompts: list[str]) -> dict[str, bool]:
    pairs = list(zip(prompts, prompts[1:]))
    after_stage1 = next((i + 2 for i, pair in enumerate(pairs) if pair == (GREEN, ON_RED)), None)
    return {
        "first_decision_not_green_pick": prompts[0] != GREEN,
        "blue_placed_on_red_or_blue": (BLUE, ON_RED) in pairs or (BLUE, ON_BLUE) in pairs,
        "oracle_sequence_sent_in_order": any(prompts[i : i + 4] == ORACLE for i in range(len(prompts))),
        "green_picked_again_after_green_on_red": after_stage1 is not None and GREEN in prompts[after_stage1:],
    }


def last_evaluation(run: Path) -> list[dict]:
    """The primary pass of a run's last evaluation (``evals.csv``)."""
    with open(run / "evals.csv") as f:
        rows = [r for r in csv.DictReader(f) if r.get("pass", "primary") == "primary"]
    if not rows:
        raise SystemExit(f"{run}: no primary evaluation rows")
    last = max(int(float(r["after_episode"])) for r in rows)
    return [r for r in rows if int(float(r["after_episode"])) == last]


def run_counts(run: Path) -> dict:
    with open(run / "episodes.csv") as f:
        episodes = list(csv.DictReader(f))[-25:]
    evals = last_evaluation(run)
    last = int(float(evals[0]["after_episode"]))
    failed = [r["prompts"].split(" | ") for r in evals if r["success"] != "True"]
    counts = Counter({"failed": len(failed)})
    for prompts in failed:
        counts.update(failure_patterns(prompts))  # True counts 1
    return {
        "run": str(run),
        "last_25_training": {
            "stage1_reached": sum(float(r["return"]) >= 1 for r in episodes),
            "tower": sum(r["success"] == "True" for r in episodes),
        },
        "last_eval": {"after_episode": last, **counts},
    }


def main() -> None:
    grid = Path(sys.argv[1])
    runs = sorted((grid / "SARL-StackTower-v2" / "sarl").glob("seed*"))
    res = [run_counts(r) for r in runs if (r / "summary.json").exists()]
    totals = Counter()
    for r in res:  # update() keeps a pattern that totals 0; adding Counters would drop it
        totals.update({k: v for k, v in r["last_eval"].items() if k != "after_episode"})
    out = {
        "command": "python experiments/stack_tower/stack_tower_grid_failures.py " + " ".join(sys.argv[1:]),
        "runs": res,
        "last_eval_totals": dict(totals),
    }
    print(json.dumps(out, indent=1))
    if len(sys.argv) > 2:
        Path(sys.argv[2]).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
