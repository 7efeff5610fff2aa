"""Tables of results in the README and docs, generated from the results folders' summary.json files.

A table of numbers from a results folder is a block between two markers::

    <!-- results-table: docs/results/compare headline -->
    ...generated...
    <!-- /results-table -->

``python scripts/results_tables.py`` rewrites every block in README.md and docs/**/*.md;
``--check`` rewrites nothing and exits 1 naming each block that differs from its folder (a
number edited by hand, or a folder that changed since), so no table can drift from its runs
(``tests/test_results_tables.py``). Kinds:

- ``runs``: any folder; one row per ``summary.json`` under it: what ran and its evaluations.
- ``grid``: a ``sarl compare`` folder (its top-level summary.json has ``rows``); per task and
  method whose runs the folder holds, the success rate at each table episode as mean ± sd over seeds (sd: sample standard
  deviation; a method that does not learn is evaluated once per seed).
- ``headline``: a ``sarl compare`` folder; one row per task at its last table episode, the
  methods as columns, and the prompt-oracle ceiling where the grid names one.
- ``families``: ``sarl pretrain-vla`` runs (``family_success``); one row per skill family. A
  folder that holds a ``summary.json`` is one run (with its scripted demos' rates, where
  recorded); otherwise one column per run under it and, where all are re-scores of one checkpoint
  (one ``vla_checkpoint``), their pool, weighted by each run's segments per family (``eval.per_family``).
- ``cells``: runs laid out ``SETTING/TASK/``; one row per task, one column per setting, its final
  success rate (and episodes evaluated): a ceiling beside another, a candidate beside the shipped one.
- ``faults``: runs against a fault-injecting ``sarl serve-vlm``; one row per fault name, with what
  each server run injected (``faults_injected``) and what each client run counted in training and
  in evaluation and retried (``vlm_faults``).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BLOCK = re.compile(r"(<!-- results-table: (\S+) (\w+) -->\n)(.*?)(<!-- /results-table -->)", re.S)
METHOD_NAMES = {"sarl": "SARL", "dsrl": "DSRL", "residual": "Residual RL", "icl_vlm": "ICL-VLM", "zero_shot": "zero-shot"}
HEADLINE_ORDER = ("sarl", "icl_vlm", "zero_shot", "dsrl", "residual")


def _pct(v: float) -> str:
    return f"{100 * v:.0f}"


def spread(values: list[float]) -> str:
    """``93 ± 3`` (percent; sample sd over seeds), or one value; the number of seeds is a column."""
    if not values:
        return "–"
    a = np.asarray(values, dtype=float)
    if a.size == 1:
        return f"{_pct(a[0])}%"
    return f"{_pct(a.mean())} ± {_pct(a.std(ddof=1))}%"


def _summary(folder: Path) -> dict:
    path = folder / "summary.json"
    if not path.exists():
        raise ValueError(f"{folder} has no summary.json")
    return json.loads(path.read_text())


def _lines(head: list[str]) -> list[str]:
    """A markdown table's header and separator."""
    return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]


def _runs(folder: Path) -> list[tuple[str, dict]]:
    """``(run, summary)`` for every ``summary.json`` under ``folder`` (``run``: its relative path)."""
    return [
        (p.parent.relative_to(folder).as_posix() or ".", json.loads(p.read_text())) for p in sorted(folder.rglob("summary.json"))
    ]


def _grid_rows(folder: Path) -> tuple[dict, list[dict], list[int], list[dict]]:
    """The compare summary, its rows whose runs this folder holds, their table episodes, and the
    rows it holds no runs of (a task version's runs moved to the archive leave their row in the
    compare's aggregate, which is not edited by hand)."""
    s = _summary(folder)
    if "rows" not in s:
        raise ValueError(f"{folder}/summary.json is not a sarl compare summary (no rows)")
    held = [(folder / r["task"] / r["method"]).is_dir() for r in s["rows"]]
    rows = [r for r, h in zip(s["rows"], held) if h]
    if not rows:
        raise ValueError(f"{folder} holds none of its summary's runs")
    episodes = sorted(int(k[2:]) for k in rows[0] if re.fullmatch(r"ep\d+", k))
    return s, rows, episodes, [r for r, h in zip(s["rows"], held) if not h]


def table_grid(folder: Path) -> str:
    _, rows, episodes, gone = _grid_rows(folder)
    lines = _lines(["task", "method", "seeds", *[f"ep {e}" for e in episodes]])
    for r in rows:
        cells = [f"`{r['task']}`", METHOD_NAMES.get(r["method"], r["method"]), str(r["seeds"])]
        cells += [spread(r[f"ep{e}"]) for e in episodes]
        lines.append("| " + " | ".join(cells) + " |")
    if gone:
        names = ", ".join(f"`{r['task']}` {METHOD_NAMES.get(r['method'], r['method'])}" for r in gone)
        lines += ["", f"Not listed (in `summary.json`, no runs in this folder): {names}."]
    return "\n".join(lines) + "\n"


def table_headline(folder: Path) -> str:
    s, rows, episodes, _ = _grid_rows(folder)
    last = episodes[-1]
    methods = [m for m in HEADLINE_ORDER if any(r["method"] == m for r in rows)]
    ceiling = s.get("ceiling") or {}
    tasks = list(dict.fromkeys(r["task"] for r in rows))
    lines = _lines(["task", *[METHOD_NAMES[m] for m in methods], "prompt-oracle ceiling", "seeds"])
    for t in tasks:
        by = {r["method"]: r for r in rows if r["task"] == t}
        cells = [f"`{t}`"] + [spread(by[m][f"ep{last}"]) if m in by else "–" for m in methods]
        c = ceiling.get(t)
        cells.append(f"{_pct(c['rate'])}%" if c else "–")
        cells.append(", ".join(sorted({str(r["seeds"]) for r in by.values()})))
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    sources = sorted({(c["episodes"], str(Path(c["source"]).parent.parent)) for c in ceiling.values() if c})
    note = "; ".join(f"{n} layouts, `{src}`" for n, src in sources)
    lines.append(
        f"Success rate at training episode {last}, mean ± sd over seeds (sample sd). "
        f"Ceiling: `sarl eval method=prompt_oracle`" + (f" ({note})." if note else ".")
    )
    return "\n".join(lines) + "\n"


def table_runs(folder: Path) -> str:
    runs = _runs(folder)
    if not runs:
        raise ValueError(f"{folder} holds no summary.json")
    lines = _lines(["run", "command", "task", "method", "seed", "episodes", "evaluations (success, %)", "final"])
    for run, s in runs:
        evals = s.get("evals") or []
        curve = " / ".join(_pct(e["success_rate"]) for e in evals if e.get("success_rate") is not None) or "–"
        final = s.get("final_success_rate")
        final = f"{_pct(final)}%" if isinstance(final, (int, float)) else "–"
        task = s.get("task")
        task = f"`{task}`" if isinstance(task, str) else ("several" if task else "–")
        seed = s.get("seed")
        cells = [
            f"`{run}`",
            str(s.get("command", "–")),
            task,
            str(s.get("method") or "–"),
            str(seed) if isinstance(seed, int) else "–",
            str(s.get("episodes", "–")),
            curve,
            final,
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def table_families(folder: Path) -> str:
    runs = [(".", _summary(folder))] if (folder / "summary.json").exists() else _runs(folder)
    runs = [(name, s) for name, s in runs if s.get("family_success")]
    if not runs:
        raise ValueError(f"{folder} holds no run with family_success")
    missing = [name for name, s in runs if ((s.get("config") or {}).get("eval") or {}).get("per_family") is None]
    if missing:
        raise ValueError(f"{folder}: runs {missing} record no config.eval.per_family (segments per family)")
    n = {name: int(s["config"]["eval"]["per_family"]) for name, s in runs}
    families = list(dict.fromkeys(f for _, s in runs for f in s["family_success"]))
    head = ["family", *(f"`{name}` ({n[name]} each)" for name, _ in runs)]
    digests = {s.get("vla_checkpoint") for _, s in runs}
    settings = {(ev.get("noise_temperature"), ev.get("push_in_bin")) for ev in (s["config"]["eval"] for _, s in runs)}
    # re-scores of one checkpoint at one setting pool; anything else sits side by side
    pooled = len(runs) > 1 and len(digests) == 1 and None not in digests and len(settings) == 1
    scripted = len(runs) == 1 and runs[0][1].get("scripted_family_success")
    head += [f"pooled ({sum(n.values())})"] if pooled else []
    head += ["scripted demos kept"] if scripted else []
    lines = _lines(head)
    for f in families:
        rates = [s["family_success"].get(f) for _, s in runs]
        cells = [f] + [f"{_pct(r)}%" if r is not None else "–" for r in rates]
        if pooled:
            have = [(r, n[name]) for r, (name, _) in zip(rates, runs) if r is not None]
            cells.append(f"**{_pct(sum(r * k for r, k in have) / sum(k for _, k in have))}%**" if have else "–")
        if scripted:
            cells.append(f"{_pct(scripted[f])}%" if f in scripted else "–")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def table_faults(folder: Path) -> str:
    columns: list[tuple[str, dict]] = []
    for run, s in _runs(folder):
        if s.get("faults_injected") is not None:  # recorded, even if nothing was injected
            columns.append((f"`{run}` injected", s["faults_injected"]))
        for part, key in (("training", "training"), ("evaluation", "evaluation"), ("retries", "client_retries")):
            if key in (s.get("vlm_faults") or {}):
                columns.append((f"`{run}` {part}", s["vlm_faults"][key]))
    if not columns:
        raise ValueError(f"{folder} holds no run with faults_injected or vlm_faults")
    names = sorted({n for _, counts in columns for n in counts})
    lines = _lines(["fault", *(c for c, _ in columns)])
    for n in names:
        lines.append(f"| {n} | " + " | ".join(str(counts.get(n, 0)) for _, counts in columns) + " |")  # recorded: 0
    return "\n".join(lines) + "\n"


def table_cells(folder: Path) -> str:
    """One row per task, one column per setting: runs laid out ``SETTING/TASK/summary.json``."""
    cells: dict[str, dict[str, dict]] = {}
    for run, s in _runs(folder):
        setting, _, task_dir = run.rpartition("/")
        if not setting or task_dir != s.get("task"):
            raise ValueError(f"{folder}/{run}: a cells table needs runs at SETTING/TASK (this run's task is {s.get('task')!r})")
        cells.setdefault(setting, {})[s["task"]] = s
    if not cells:
        raise ValueError(f"{folder} holds no run")
    tasks = sorted({t for col in cells.values() for t in col})
    lines = _lines(["task", *(f"`{c}`" for c in cells)])
    for t in tasks:
        row = []
        for col in cells.values():
            s = col.get(t)
            row.append("–" if s is None else f"{_pct(s['final_success_rate'])}% ({s['episodes']})")
        lines.append(f"| `{t}` | " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


KINDS = {
    "cells": table_cells,
    "runs": table_runs,
    "grid": table_grid,
    "headline": table_headline,
    "families": table_families,
    "faults": table_faults,
}


def render(folder: str, kind: str, root: Path = ROOT) -> str:
    if kind not in KINDS:
        raise ValueError(f"unknown table kind {kind!r}; kinds: {', '.join(KINDS)}")
    return KINDS[kind](root / folder)


def update(text: str, root: Path = ROOT) -> tuple[str, list[str]]:
    """``text`` with every block regenerated, and the blocks that differed (``folder kind``)."""
    stale: list[str] = []

    def fill(m: re.Match) -> str:
        body = render(m.group(2), m.group(3), root)
        if body != m.group(4):
            stale.append(f"{m.group(2)} {m.group(3)}")
        return m.group(1) + body + m.group(5)

    return BLOCK.sub(fill, text), stale


def documents(root: Path = ROOT) -> list[Path]:
    return [root / "README.md", *sorted((root / "docs").rglob("*.md"))]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="change nothing; exit 1 if a block differs from its folder")
    ap.add_argument("files", nargs="*", type=Path, help="default: README.md and docs/**/*.md")
    a = ap.parse_args(argv)
    bad = []
    for path in a.files or documents():
        text = path.read_text()
        new, stale = update(text)
        bad += [f"{path}: {s}" for s in stale]
        if stale and not a.check:
            path.write_text(new)
    if bad:
        verb = "differ from their results folders" if a.check else "regenerated"
        print(f"{len(bad)} table(s) {verb}:\n  " + "\n  ".join(bad), file=sys.stderr)
    return 1 if bad and a.check else 0


if __name__ == "__main__":
    raise SystemExit(main())
