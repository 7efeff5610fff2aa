"""`sarl compare`: every method on every task and seed, then the paper's figure and a table.

Each (task, method, seed) is one ``sarl train`` run in its own process, seed-major order, where
``launcher`` puts it (:mod:`.launchers`: ``jobs`` at a time on this machine by default; tasks on a Ray
cluster; Slurm jobs through submitit), written to ``out/<task>/<method>/seed<s>/`` with ``resume=true``: a finished
run (its ``summary.json``, written atomically, exists) is kept, an interrupted one continues from
its checkpoint, so ``sarl compare`` can be re-run until the grid is complete; a run whose training
process is alive (it holds ``run.lock``) is left to it, so several compares can share a grid.
``start_until_min``: on a machine held for a limited time (a cluster job, a work session), no run
starts later than that many minutes after the compare did; the runs already going finish, the
rest are listed as not started and the next ``sarl compare`` starts them (a run cut off mid-way
resumes from its checkpoint, but only where the checkpoint survives the machine).
A kept or continued run must have been made with the settings and artefacts asked for now (its
``run.json`` manifest is compared before anything is launched; else it is an error naming each
differing key, never a silent mix). Every run gets ``+experiment=<protocol>`` (the protocol's
file, ``configs/experiment/``; default ``grid``, the published one), then ``common`` plus
``overrides[<method>]``.
Ctrl-C (or SIGTERM): no new run starts, each running one gets one SIGINT (it runs in its own
session, so a terminal's Ctrl-C reaches it only this way) and writes its checkpoint; the compare
waits for them and exits 130, and the same command continues the grid.

Then, from all summaries found: ``curves.png`` (eval success vs training episodes, mean +- standard
error over seeds, one panel per task; methods that do not learn are flat lines),
``curves_env_steps.png`` (the same against environment steps), ``compare.md`` (table) and
``summary.json`` (everything in the table, machine-readable).

``ceiling``: a directory of ``sarl eval method=prompt_oracle`` runs (``<dir>/<task>/summary.json``,
``make premise`` writes ``docs/results/premise/prompt_oracle-flow``): what the prompt space holds,
drawn in each task's panel and set beside SARL in the table. A ceiling made with another VLA or
VLA checkpoint than the task's runs is left out, with the reason in ``summary.json``.
"""

from __future__ import annotations

import json
import shlex
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from ..recipes.methods import METHODS
from ..utils.lifecycle import RunInterrupted, StopRequest
from ..utils.outputs import write_summary
from ..utils.run_dir import RunDirError, read_json
from .launchers import HELD, NOT_STARTED, STOPPED, make_launcher

LABELS = {"sarl": "SARL", "dsrl": "DSRL", "residual": "Residual RL", "icl_vlm": "ICL-VLM", "zero_shot": "zero-shot"}
COLOURS = {"sarl": "C0", "dsrl": "C1", "residual": "C2", "icl_vlm": "C3", "zero_shot": "0.4"}
#: What each SARL-Bench task tests (docs/sarl-bench.md); the must-show margin is over multi-stage ones.
TASK_KIND = {
    "SARL-PlaceCubeOnPlate-v2": "single-stage",
    "SARL-HammerToPlateThenGrasp-v3": "multi-stage (unknown noun)",
    "SARL-RightPlateAndBin-v3": "multi-stage",
    "SARL-LeftmostCubeToLargestPlate-v3": "referring expression",
    "SARL-StackTower-v2": "multi-stage",
    "SARL-BothCubesInBin-v2": "multi-stage",
}


def run_dir(out: Path, task: str, method: str, seed: int) -> Path:
    return out / task / method / f"seed{seed}"


def run_overrides(cfg: DictConfig, task: str, method: str, seed: int) -> list[str]:
    extra = list(cfg.common) + list((cfg.overrides or {}).get(method, []) or [])
    video = "true" if seed == int(cfg.video_seed) else "false"
    imports = list(cfg.env.imports) if "env" in cfg and cfg.env.get("imports") else []
    plug = [f"env.imports=[{','.join(str(m) for m in imports)}]"] if imports else []
    workers = int(cfg.env.get("num_workers", 1)) if "env" in cfg else 1
    plug += [f"env.num_workers={workers}"] if workers != 1 else []
    experiment = [f"+experiment={cfg.protocol}"] if cfg.get("protocol") else []
    return [
        *experiment,
        f"method={method}",
        f"task={task}",
        f"seed={seed}",
        f"threads={int(cfg.threads)}",
        f"video.enabled={video}",
        *plug,
        *extra,
        "resume=true",
    ]


def expand_experiment(overrides: list[str]) -> list[str]:
    """``overrides`` with ``+experiment=X`` replaced by the ``key=value`` of every value it changes
    (for the overrides' method): what a config without the experiment needs to equal one with it."""
    from ..configs import load_config
    from ..utils.run_dir import flatten

    exp = [o for o in overrides if o.startswith("+experiment=")]
    if not exp:
        return list(overrides)
    rest = [o for o in overrides if not o.startswith("+experiment=")]
    method = [o for o in rest if o.startswith("method=")]
    with_exp = flatten(OmegaConf.to_container(load_config("train", [*exp, *method]), resolve=True))
    without = flatten(OmegaConf.to_container(load_config("train", method), resolve=True))
    changed = [f"{k}={json.dumps(v) if isinstance(v, (list, dict)) else v}" for k, v in with_exp.items() if without.get(k) != v]
    return [*changed, *rest]


def _check_kept(summary: dict, overrides: list[str], where: Path) -> None:
    """A finished run from before run manifests (no ``run.json``) is reused only if its summary's
    config has the values asked for now."""
    conf = summary.get("config", {})
    bad = []
    for o in expand_experiment(overrides):
        key, _, want = o.partition("=")
        key = key.lstrip("+")
        if key in ("resume", "threads", "video.enabled", "eval.greedy_also"):  # they change no result
            continue
        node = conf
        for part in key.split("."):
            node = node.get(part) if isinstance(node, dict) else None
        if node is None and want.lower() in ("null", "none"):
            continue
        if isinstance(node, dict) and "name" in node:  # a config group (vla=flow): its name
            node = node["name"]
        got = json.dumps(node) if isinstance(node, (list, dict)) else str(node)
        if got.replace(" ", "").lower() != want.replace(" ", "").lower().strip("'\""):
            bad.append(f"{key}: run has {got}, asked {want}")
    vla = conf.get("vla") or {}
    if vla.get("name") == "flow":
        from ..vla.flow import checkpoint_digest

        want = checkpoint_digest(vla.get("checkpoint"))
        if summary.get("vla_checkpoint") != want:
            bad.append(f"FlowVLA checkpoint: run has {summary.get('vla_checkpoint')}, current is {want}")
    if bad:
        raise RunDirError(f"{where} was made with other settings ({'; '.join(bad)}); move it away or change the overrides")


def planned_manifest(d: Path, overrides: list[str]) -> dict:
    """The manifest a ``sarl train`` with these overrides would write into run dir ``d``."""
    from ..configs import load_config
    from ..utils.run_dir import make_manifest

    return make_manifest(load_config("train", [*overrides, f"out={d}"]), "train")


def _check_manifest(d: Path, overrides: list[str]) -> None:
    """A run on disk (finished or not) is kept only if its manifest matches what is asked now."""
    from ..utils.run_dir import MANIFEST, RunDirError, manifest_diff, read_json

    diff = manifest_diff(read_json(d / MANIFEST), planned_manifest(d, overrides))
    if diff:
        raise RunDirError(
            f"{d} was made with other settings ({len(diff)} differ):\n"
            + "\n".join(diff)
            + "\nmove it away or change the overrides"
        )


def run_grid(cfg: DictConfig, out: Path, tasks: list[str]) -> list[str]:
    """Run whatever is missing; returns the failures (as 'task/method/seed: log')."""
    todo = []
    # Seed-major: a grid cut short still covers every task and method at the first seeds.
    for seed in cfg.seeds:
        for task in tasks:
            for method in cfg.methods:
                d = run_dir(out, task, method, int(seed))
                ov = run_overrides(cfg, task, method, int(seed))
                if (d / "run.json").exists():
                    _check_manifest(d, ov)  # finished or not: the same settings, or an error
                elif (d / "summary.json").exists():
                    _check_kept(read_json(d / "summary.json"), ov, d)  # made before run manifests existed
                if (d / "summary.json").exists():
                    continue
                todo.append((d, [sys.executable, "-m", "sarl_torchrl.cli", "train", *ov, f"out={d}"]))
    if bool(cfg.dry_run):
        for _, cmd in todo:
            print(shlex.join(cmd[2:]))
        return []
    failures, not_started, stopped = [], [], []
    limit = cfg.get("start_until_min")
    deadline = None if limit is None else time.time() + 60.0 * float(limit)  # wall clock: a remote node checks it
    launcher = make_launcher(cfg, out)
    with (
        StopRequest() as stop,
        ThreadPoolExecutor(max_workers=launcher.jobs or max(1, len(todo))) as pool,
        tqdm(total=len(todo), desc=f"compare runs ({launcher.name})", unit="run") as bar,
    ):
        stop.on_request(launcher.stop)
        futures = {pool.submit(launcher.launch, cmd, d, deadline): d for d, cmd in todo}
        try:
            for fut, d in futures.items():
                rc = fut.result()
                if rc == NOT_STARTED:
                    not_started.append(str(d))
                elif rc in (STOPPED, 130):  # not started after the stop request / checkpointed and stopped
                    stopped.append(str(d))
                elif rc == HELD:
                    failures.append(f"{d}: its run.lock stayed held (another process writes it), see {d / 'run.log'}")
                elif rc not in (0, None):
                    failures.append(f"{d}: {'exit ' if isinstance(rc, int) else ''}{rc}, see {d / 'run.log'}")
                bar.update(1)
                bar.set_postfix(failed=len(failures), not_started=len(not_started))
        finally:
            launcher.close()
    if stop.requested:
        raise RunInterrupted(
            f"stopped on {stop.signal_name}: {len(stopped)} run(s) checkpointed or not started "
            f"(e.g. {stopped[0] if stopped else '-'}), {len(failures)} failed; the same command continues the grid"
        )
    if not_started:
        print(
            f"sarl compare: {len(not_started)} run(s) not started (start_until_min={limit}), e.g. {not_started[0]}; "
            "run the same sarl compare again to start them",
            file=sys.stderr,
        )
    return failures


# ------------------------------------------------------------------------------ aggregation
def collect(out: Path, tasks: list[str], methods: list[str], seeds: list[int]) -> dict:
    """{task: {method: [summary per finished seed]}}."""
    found: dict = {}
    for task in tasks:
        for method in methods:
            runs = []
            for seed in seeds:
                p = run_dir(out, task, method, int(seed)) / "summary.json"
                if p.exists():
                    runs.append(read_json(p))
            if runs:
                found.setdefault(task, {})[method] = runs
    return found


def task_code_versions(out: Path, found: dict, seeds: list[int]) -> dict[str, list[str]]:
    """{task: the task-source versions its finished runs were made with, oldest first}, where there is more than one.

    Each version is named by its commit in :mod:`sarl_torchrl.envs.task_code` (the digest's first 12
    characters if unlisted); only listed versions pass :func:`run_grid`'s manifest check together.
    """
    from ..envs.task_code import EQUIVALENT_TASK_CODE
    from ..utils.run_dir import MANIFEST

    versions = {}
    for task, per in found.items():
        listed = EQUIVALENT_TASK_CODE.get(task, [])
        names, order = {d: c for c, d in listed}, {d: i for i, (_, d) in enumerate(listed)}
        made = set()
        for method in per:
            for seed in seeds:
                d = run_dir(out, task, method, int(seed))
                if (d / "summary.json").exists() and (d / MANIFEST).exists():
                    made.add((read_json(d / MANIFEST).get("digests") or {}).get("task_code") or "?")
        if len(made) > 1:
            versions[task] = [names.get(d, d[:12]) for d in sorted(made, key=lambda d: (order.get(d, len(order)), d))]
    return versions


def left_out(out: Path, tasks: list[str], methods: list[str], seeds: list[int]) -> list[str]:
    """Finished runs under `out` that this table does not cover (another method, task or seed).

    `sarl compare` rewrites `compare.md` for the grid it was asked for, so a partial call (say one
    method) would otherwise drop the rest of a grid from the table without a word.
    """
    asked = {(t, m, f"seed{int(s)}") for t in tasks for m in methods for s in seeds}
    return sorted(
        "/".join(p.parent.relative_to(out).parts)
        for p in out.glob("*/*/seed*/summary.json")
        if tuple(p.parent.relative_to(out).parts) not in asked
    )


def ceilings(directory: str | Path | None, found: dict) -> tuple[dict, dict]:
    """``({task: {rate, episodes, vla, vla_checkpoint}}, {task: why left out})`` from prompt-oracle runs."""
    if not directory:
        return {}, {}
    ok, skipped = {}, {}
    for task, per in found.items():
        p = Path(directory) / task / "summary.json"
        if not p.exists():
            skipped[task] = f"no {p}"
            continue
        c = read_json(p)
        made = {(r.get("vla"), r.get("vla_checkpoint")) for runs in per.values() for r in runs if r.get("vla_checkpoint")}
        if made and made != {(c.get("vla"), c.get("vla_checkpoint"))}:
            skipped[task] = f"{p} was made with VLA {c.get('vla')} {c.get('vla_checkpoint')}, the runs with {sorted(made)}"
            continue
        ok[task] = {
            "rate": float(c["final_success_rate"]),
            "episodes": int(c.get("episodes", 0)),
            "vla": c.get("vla"),
            "vla_checkpoint": c.get("vla_checkpoint"),
            "source": str(p),
        }
    return ok, skipped


def curve(runs: list[dict], x: str = "episode") -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """x, mean and standard error of eval success over the seeds, and how many seeds.

    ``x="episode"``: the seeds that share each evaluation episode. ``x="env_steps"``: seeds reach
    an evaluation after different numbers of environment steps, so each evaluation index is
    averaged (x = mean steps); runs that did not log environment steps are left out.
    """
    if x == "env_steps":
        runs = [r for r in runs if all(e.get("env_steps") is not None for e in r["evals"])]
        by: dict[float, list[tuple[float, float]]] = {}
        for r in runs:
            for i, e in enumerate(r["evals"]):
                by.setdefault(i, []).append((float(e["env_steps"]), e["success_rate"]))
    else:
        by = {}
        for r in runs:
            for e in r["evals"]:
                by.setdefault(float(e["episode"]), []).append((float(e["episode"]), e["success_rate"]))
        by = dict(sorted(by.items()))
    xs = np.array([np.mean([a for a, _ in v]) for v in by.values()])
    vals = [[b for _, b in v] for v in by.values()]
    mean = np.array([np.mean(v) for v in vals])
    se = np.array([np.std(v, ddof=1) / np.sqrt(len(v)) if len(v) > 1 else 0.0 for v in vals])
    return xs, mean, se, len(runs)


def table_rows(found: dict, checkpoints: list[int]) -> list[dict]:
    rows = []
    for task, per in found.items():
        for method, runs in per.items():
            learns = any(r.get("learns", True) for r in runs)
            row = {"task": task, "kind": TASK_KIND.get(task, "?"), "method": method, "seeds": len(runs), "learns": learns}
            for c in checkpoints:
                vals = []
                for r in runs:
                    if not learns:
                        vals.append(r["evals"][-1]["success_rate"])
                        continue
                    hit = [e["success_rate"] for e in r["evals"] if e["episode"] == c]
                    if hit:
                        vals.append(hit[0])
                row[f"ep{c}"] = vals
            last = checkpoints[-1] if checkpoints else None
            greedy = [
                e["greedy_success_rate"] for r in runs for e in r["evals"] if e["episode"] == last and "greedy_success_rate" in e
            ]
            row["greedy_last"] = greedy
            row["wall_time_min"] = float(np.mean([r.get("wall_time_s", 0) for r in runs])) / 60
            steps = [r.get("env_steps") for r in runs]
            row["env_steps"] = float(np.mean(steps)) if all(v is not None for v in steps) else None  # older runs lack it
            rows.append(row)
    return rows


def margins(rows: list[dict], final: int, seeds: int | None = None) -> dict:
    """Per task: SARL's mean success at ``final`` minus the best other learner/ICL-VLM's.

    ``missing`` names each baseline with fewer than ``seeds`` runs at ``final`` (the grid asks for
    ``seeds``): a margin over one seed of a baseline is not the grid's margin yet.
    """
    out = {}
    by_task: dict = {}
    for r in rows:
        by_task.setdefault(r["task"], {})[r["method"]] = r
    for task, per in by_task.items():
        sarl = per.get("sarl", {}).get(f"ep{final}")
        others = {m: per[m][f"ep{final}"] for m in ("dsrl", "residual", "icl_vlm") if m in per and per[m][f"ep{final}"]}
        if not sarl or not others:
            continue
        best = max(others, key=lambda m: np.mean(others[m]))
        want = seeds or 1
        have = {m: len(others.get(m, [])) for m in ("dsrl", "residual", "icl_vlm")}
        missing = [f"{LABELS[m]} {n} of {want} seed{'s' * (want != 1)}" for m, n in have.items() if n < want]
        out[task] = {
            "sarl": float(np.mean(sarl)),
            "best_other": best,
            "best_other_success": float(np.mean(others[best])),
            "margin": float(np.mean(sarl) - np.mean(others[best])),
            "complete": not missing,
            "missing": missing,
        }
    return out


def _fmt(vals: list[float]) -> str:
    if not vals:
        return "–"
    per = ", ".join(f"{100 * v:.0f}" for v in vals)
    return f"{100 * np.mean(vals):.0f}% ({per})"


def _steps(v: float | None) -> str:
    return "–" if v is None else f"{v:.0f}"


def write_table(
    path: Path,
    rows: list[dict],
    checkpoints: list[int],
    marg: dict,
    command: str,
    settings: str = "",
    made_by: str = "Made by",
    ceiling: dict | None = None,
) -> None:
    head = (
        "| task | kind | method | seeds | "
        + " | ".join(f"ep {c}" for c in checkpoints)
        + f" | ep {checkpoints[-1]}, greedy | env steps / run | wall time / run |"
    )
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        cells = [_fmt(r[f"ep{c}"]) if r["learns"] else (_fmt(r[f"ep{c}"]) + " *") for c in checkpoints]
        lines.append(
            f"| `{r['task']}` | {r['kind']} | {LABELS.get(r['method'], r['method'])} | {r['seeds']} | "
            + " | ".join(cells)
            + f" | {_fmt(r['greedy_last'])} | {_steps(r['env_steps'])} | {r['wall_time_min']:.1f} min |"
        )
    lines += [
        "",
        "Eval success rate after that many training episodes, mean over seeds (per seed in brackets).",
        "\\* does not learn: one evaluation on the same layouts, shown in every column. "
        "Greedy: SARL's extra evaluation acting greedily over the mask (`eval.greedy_also`; DSRL and Residual RL "
        "always evaluate the SAC policy's mode).",
        "",
    ]
    if marg:
        lines += [
            "| task | SARL at the last episode | best of DSRL / Residual / ICL-VLM | margin (points) |",
            "|---|---|---|---|",
        ]
        for task, m in marg.items():
            lines.append(
                f"| `{task}` | {100 * m['sarl']:.0f}% | {LABELS[m['best_other']]} {100 * m['best_other_success']:.0f}%"
                f"{' (not all run yet: ' + '; '.join(m['missing']) + ')' if m['missing'] else ''} | {100 * m['margin']:+.0f} |"
            )
        lines.append("")
    if ceiling:
        sarl = {r["task"]: r[f"ep{checkpoints[-1]}"] for r in rows if r["method"] == "sarl"}
        lines += [
            f"| task | prompt-oracle ceiling | SARL at episode {checkpoints[-1]} | share of the ceiling |",
            "|---|---|---|---|",
        ]
        for task, c in ceiling.items():
            got = sarl.get(task)
            share = f"{100 * np.mean(got) / c['rate']:.0f}%" if got and c["rate"] > 0 else "–"
            lines.append(
                f"| `{task}` | {100 * c['rate']:.0f}% ({c['episodes']} layouts, {c['vla']}) | {_fmt(got or [])} | {share} |"
            )
        lines += [
            "",
            "Ceiling: the closed-loop prompt oracle with the same VLA checkpoint (`sarl eval method=prompt_oracle`).",
            "",
        ]
    if settings:
        lines += [settings, ""]
    lines += [f"{made_by}: `{command}`", ""]
    path.write_text("\n".join(lines))


def plot(path: Path, found: dict, methods: list[str], x: str, num_episodes: int, ceiling: dict | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = list(found)
    cols = min(3, max(1, len(tasks)))
    rows = -(-len(tasks) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), squeeze=False)
    for ax, task in zip(axes.flat, tasks):
        xmax = 0.0
        for method in methods:
            runs = found[task].get(method)
            if not runs or not any(r.get("learns", True) for r in runs):
                continue
            xs, mean, se, n = curve(runs, x)
            xmax = max(xmax, float(xs.max()) if len(xs) else 0.0)
            ax.plot(xs, mean, "o-", ms=3, color=COLOURS.get(method), label=f"{LABELS.get(method, method)} (n={n})")
            ax.fill_between(xs, mean - se, mean + se, color=COLOURS.get(method), alpha=0.2)
        xmax = xmax or float(num_episodes)
        for method in methods:
            runs = found[task].get(method)
            if not runs or any(r.get("learns", True) for r in runs):
                continue
            vals = [r["final_success_rate"] for r in runs]
            m = float(np.mean(vals))
            se = float(np.std(vals, ddof=1) / np.sqrt(len(vals))) if len(vals) > 1 else 0.0
            ax.plot([0, xmax], [m, m], "--", color=COLOURS.get(method), label=f"{LABELS.get(method, method)} (n={len(vals)})")
            ax.fill_between([0, xmax], [m - se] * 2, [m + se] * 2, color=COLOURS.get(method), alpha=0.12)
        c = (ceiling or {}).get(task)
        if c:
            ax.plot([0, xmax], [c["rate"]] * 2, ":", color="k", lw=1.2, label=f"prompt oracle ({c['rate']:.0%})")
        ax.set_title(f"{task}\n{TASK_KIND.get(task, '')}", fontsize=8)
        ax.set_ylim(-0.03, 1.03)
        ax.set_xlabel("training episodes" if x == "episode" else "environment steps (training)", fontsize=8)
        ax.set_ylabel("eval success rate", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=6, loc="upper left")
    for ax in list(axes.flat)[len(tasks) :]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run(cfg: DictConfig) -> dict:
    from ..envs.tasks import TASKS, selected_tasks

    out = Path(cfg.out)
    tasks = selected_tasks(cfg.task)
    task_arg = cfg.task if isinstance(cfg.task, str) else list(tasks)  # a list from the command line is a ListConfig
    unknown = [t for t in tasks if t not in TASKS]
    bad_methods = [m for m in cfg.methods if m not in METHODS]
    if unknown or bad_methods:
        raise ValueError(f"unknown task(s) {unknown} / method(s) {bad_methods}; tasks: {list(TASKS)}, methods: {list(METHODS)}")
    failures = [] if bool(cfg.aggregate_only) else run_grid(cfg, out, tasks)
    if bool(cfg.dry_run):
        return {
            "command": "compare",
            "task": task_arg,
            "method": "compare",
            "seed": list(cfg.seeds),
            "episodes": 0,
            "evals": [],
            "final_success_rate": None,
            "dry_run": True,
        }
    found = collect(out, tasks, list(cfg.methods), [int(s) for s in cfg.seeds])
    checkpoints = [int(c) for c in cfg.table_episodes]
    rows = table_rows(found, checkpoints)
    marg = margins(rows, checkpoints[-1], seeds=len(cfg.seeds))
    ceiling, ceiling_skipped = ceilings(cfg.get("ceiling"), found)
    for task, why in ceiling_skipped.items():
        print(f"sarl compare: no prompt-oracle ceiling for {task}: {why}", file=sys.stderr)
    out.mkdir(parents=True, exist_ok=True)
    if found:
        plot(out / "curves.png", found, list(cfg.methods), "episode", int(cfg.num_episodes), ceiling)
        plot(out / "curves_env_steps.png", found, list(cfg.methods), "env_steps", int(cfg.num_episodes))
    argv = sys.argv[1:] if sys.argv[1:2] == ["compare"] else ["compare"]
    per = {m: list(v) for m, v in (cfg.overrides or {}).items() if v and m in cfg.methods}
    settings = (
        f"Every run: `{' '.join(cfg.common)}`"
        + "".join(f"; {m}: `{' '.join(v)}`" for m, v in per.items())
        + ". Training episodes use seeds `seed * 100003 + episode`, evaluations the layouts `7000000 + i`."
    )
    versions = task_code_versions(out, found, [int(s) for s in cfg.seeds])
    if versions:
        settings += (
            " Task sources: "
            + "; ".join(f"`{t}` {len(v)} versions ({', '.join(v)})" for t, v in versions.items())
            + ", each set listed in `sarl_torchrl/envs/task_code.py` as giving identical episodes"
            " (`docs/results/task_code_equivalence/`)."
        )
    made_by = (
        "Table rebuilt from the runs on disk (the same command without `aggregate_only=true` makes them) by"
        if bool(cfg.aggregate_only)
        else "Made by"
    )
    write_table(out / "compare.md", rows, checkpoints, marg, shlex.join(["sarl", *argv]), settings, made_by, ceiling)
    final = {
        f"{r['task']}/{r['method']}": (float(np.mean(r[f"ep{checkpoints[-1]}"])) if r[f"ep{checkpoints[-1]}"] else None)
        for r in rows
    }
    summary = {
        "command": "compare",
        "task": task_arg,
        "method": "compare",
        "seed": [int(s) for s in cfg.seeds],
        "episodes": int(cfg.num_episodes),
        "evals": [],
        "final_success_rate": final,
        "rows": rows,
        "task_code_versions": versions,
        "sarl_margin_at_last_episode": marg,
        "ceiling": ceiling,
        "ceiling_skipped": ceiling_skipped,
        "failures": failures,
        "missing": [
            f"{t}/{m}/seed{s}"
            for t in tasks
            for m in cfg.methods
            for s in cfg.seeds
            if not (run_dir(out, t, m, int(s)) / "summary.json").exists()
        ],
        "left_out": left_out(out, tasks, list(cfg.methods), [int(s) for s in cfg.seeds]),
        "config": OmegaConf.to_container(cfg, resolve=True),
    }
    write_summary(out, summary)
    if summary["left_out"]:
        print(
            f"sarl compare: {len(summary['left_out'])} finished run(s) in {out} are not in this table "
            f"(not among task={cfg.task} methods={list(cfg.methods)} seeds={list(cfg.seeds)}), e.g. "
            f"{summary['left_out'][0]}; name them and pass aggregate_only=true to rebuild the whole table",
            file=sys.stderr,
        )
    if failures:
        print("sarl compare: failed runs:\n  " + "\n  ".join(failures), file=sys.stderr)
    return summary
