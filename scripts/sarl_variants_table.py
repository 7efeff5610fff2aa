"""SARL variants side by side, from `sarl compare` grids: success, episodes to 80%, VLM-free deployment.

Usage: python scripts/sarl_variants_table.py OUT LABEL=GRID [LABEL=GRID ...]
  e.g. python scripts/sarl_variants_table.py docs/results/sarl_variants \
         "one-hot=docs/results/compare" "prompt embedding=docs/results/compare_prompt_embedding" \
         "one-hot, sparse=docs/results/compare_sparse"

Each GRID holds TASK/sarl/seedS/summary.json (what `sarl compare` writes). Writes OUT/variants.md and
OUT/variants.json. Runs made with another VLA checkpoint than the first grid's are refused, so one
table never mixes checkpoints; a (task, variant) with fewer seeds than the others says so.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from sarl_torchrl.grid.compare import collect, curve

THRESHOLD = 0.8


def load(grid: Path) -> dict[str, list[dict]]:
    """task -> the finished SARL run summaries of one grid (``sarl compare``'s layout, read by its ``collect``)."""
    found = list(grid.glob("*/sarl/seed*/summary.json"))
    tasks = sorted({p.parts[-4] for p in found})
    seeds = sorted({int(p.parent.name.removeprefix("seed")) for p in found})
    runs = {t: per["sarl"] for t, per in collect(grid, tasks, ["sarl"], seeds).items()}
    finished = {
        t: [s for s in rs if s.get("episodes") == s.get("config", {}).get("train", {}).get("num_episodes", s.get("episodes"))]
        for t, rs in runs.items()
    }
    return {t: rs for t, rs in finished.items() if rs}


def episodes_to(evals: list[dict], threshold: float = THRESHOLD) -> int | None:
    """First evaluation (training episodes) whose success rate reaches ``threshold``; None if none does."""
    return next((e["episode"] for e in sorted(evals, key=lambda e: e["episode"]) if e["success_rate"] >= threshold), None)


def mean_curve(runs: list[dict]) -> dict[int, float]:
    """Evaluation episode -> mean success over the seeds (``sarl compare``'s curve)."""
    xs, mean, _, _ = curve(runs)
    return {int(x): float(m) for x, m in zip(xs, mean)}


def summarise(runs: list[dict]) -> dict:
    final = max(set.intersection(*[{e["episode"] for e in r["evals"]} for r in runs]))
    last = [next(e for e in r["evals"] if e["episode"] == final) for r in runs]
    curve = mean_curve(runs)
    out = {
        "seeds": [r["seed"] for r in runs],
        "final_episode": final,
        "success": curve,
        "per_seed_final": [e["success_rate"] for e in last],
        "episodes_to_80_mean_curve": episodes_to([{"episode": c, "success_rate": v} for c, v in curve.items()]),
        "episodes_to_80_per_seed": [episodes_to(r["evals"]) for r in runs],
        "vlm_calls_per_episode": (
            float(np.mean([e["vlm_calls_per_episode"] for e in last]))
            if all("vlm_calls_per_episode" in e for e in last)
            else None
        ),
    }
    if all("vlm_free_success_rate" in e for e in last):
        out["vlm_free_success"] = float(np.mean([e["vlm_free_success_rate"] for e in last]))
        out["vlm_free_per_seed"] = [e["vlm_free_success_rate"] for e in last]
        out["vlm_free_vlm_calls_per_episode"] = float(np.mean([e["vlm_free_vlm_calls_per_episode"] for e in last]))
    return out


def build(grids: list[tuple[str, Path]]) -> dict:
    loaded = [(label, load(g)) for label, g in grids]
    checkpoints = {(label, s["vla_checkpoint"]) for label, per in loaded for rs in per.values() for s in rs}
    made = {c for _, c in checkpoints}
    if len(made) > 1:
        raise SystemExit(f"the grids mix VLA checkpoints {sorted(checkpoints)}: one table per checkpoint")
    tasks = sorted({t for _, per in loaded for t in per})
    table = {t: {label: summarise(per[t]) for label, per in loaded if per.get(t)} for t in tasks}
    return {"vla_checkpoint": next(iter(made), None), "grids": {label: str(g) for label, g in grids}, "tasks": table}


def _pct(v: float | None) -> str:
    return "–" if v is None else f"{100 * v:.0f}%"


def _num(v: float | None) -> str:
    return "–" if v is None else f"{v:.1f}"


def _eps(v: int | None, final: int) -> str:
    return f"> {final}" if v is None else str(v)


def markdown(result: dict, command: str) -> str:
    labels = list(result["grids"])
    checkpoints = sorted({c for per in result["tasks"].values() for s in per.values() for c in s["success"]})
    lines = [
        f"Made by `{command}` (VLA checkpoint `{result['vla_checkpoint']}`).",
        "",
        "## Success and episodes to 80%",
        "",
        "| task | variant | seeds | "
        + " | ".join(f"@{c}" for c in checkpoints)
        + " | per seed, last | episodes to 80% (mean curve; per seed) |",
        "|---|---|---|" + "---|" * len(checkpoints) + "---|---|",
    ]
    for task, per in result["tasks"].items():
        for label in labels:
            if label not in per:
                lines.append(f"| `{task}` | {label} | 0 |" + " – |" * len(checkpoints) + " – | – |")
                continue
            s = per[label]
            cells = " | ".join(_pct(s["success"].get(c)) for c in checkpoints)
            seeds = ", ".join(f"{100 * v:.0f}" for v in s["per_seed_final"])
            to80 = ", ".join(_eps(v, s["final_episode"]) for v in s["episodes_to_80_per_seed"])
            lines.append(
                f"| `{task}` | {label} | {len(s['seeds'])} | {cells} | {seeds} | "
                f"{_eps(s['episodes_to_80_mean_curve'], s['final_episode'])}; {to80} |"
            )
    lines += [
        "",
        "## VLM-gated vs VLM-free deployment, after the last training episode",
        "",
        "| task | variant | VLM-gated success | VLM calls / episode | VLM-free success (per seed) | VLM calls / episode |",
        "|---|---|---|---|---|---|",
    ]
    for task, per in result["tasks"].items():
        for label in labels:
            s = per.get(label)
            if s is None or "vlm_free_success" not in s:
                continue
            seeds = ", ".join(f"{100 * v:.0f}" for v in s["vlm_free_per_seed"])
            lines.append(
                f"| `{task}` | {label} | {_pct(s['success'][s['final_episode']])} | {_num(s['vlm_calls_per_episode'])} | "
                f"{_pct(s['vlm_free_success'])} ({seeds}) | {s['vlm_free_vlm_calls_per_episode']:.1f} |"
            )
    lines += [
        "",
        f"Episodes to 80%: the first evaluation whose success rate is at least {100 * THRESHOLD:.0f}% "
        '(evaluations every `eval.eval_every` episodes); "> N": not within the N training episodes.',
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str]) -> str:
    if len(argv) < 2 or any("=" not in a for a in argv[1:]):
        raise SystemExit(__doc__)
    out = Path(argv[0])
    grids = [(a.split("=", 1)[0], Path(a.split("=", 1)[1])) for a in argv[1:]]
    for label, g in grids:
        if not g.is_dir():
            raise SystemExit(f"{label}: {g} is not a directory")
    result = build(grids)
    command = "python scripts/sarl_variants_table.py " + " ".join(f'"{a}"' if " " in a else a for a in argv)
    out.mkdir(parents=True, exist_ok=True)
    md = markdown(result, command)
    (out / "variants.md").write_text(md)
    (out / "variants.json").write_text(json.dumps({"command": command, **result}, indent=2) + "\n")
    return md


if __name__ == "__main__":
    print(main(sys.argv[1:]))
