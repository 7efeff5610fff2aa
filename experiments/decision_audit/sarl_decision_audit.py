"""Where a finished SARL run loses its evaluation episodes: the candidates, the Q-function's choice, or the VLA.

    python experiments/decision_audit/sarl_decision_audit.py OUT RUN_DIR [RUN_DIR ...] [--vlm-free] [--greedy]

Each RUN_DIR must keep its ``checkpoint/`` (the run's state after its last evaluation). The
script rebuilds the run, loads that state and replays its last evaluation pass: the same
layouts, the same random streams (``recipes.services.Evaluator.isolated`` seeds them from the run's
seed and episode), so the episodes are the ones in the run's ``evals.csv``, which it checks
prompt for prompt. The one addition is the task's closed-loop prompt oracle, read in the worker
(``OraclePrompt``, which draws no random number), so every decision is logged with the prompt
the oracle would send in that state.

A decision *advances* when the oracle's plan moves forward: the index of its first step not yet
done (a pick: the object is held; a place: its stage flag is set) is higher after the decision
than before, or the episode succeeds. A place that drops the cube beside its target sends the
plan back to the pick: that does not advance. A failed episode is charged to its first decision
that did not advance:

- ``not offered``: the oracle's prompt was not among the candidates (the VLM's proposals);
- ``offered, not chosen``: it was, and the policy sent another prompt (``p_oracle``: the
  probability softmax(Q/T) gave the oracle's prompt there, so a low value is the Q-function's
  ranking and a high one the sampling);
- ``chosen, VLA failed``: the policy sent the oracle's prompt and the VLA did not carry it out;
- ``every decision advanced``: the episode ran out of decisions (or failed its final check).

Writes ``OUT/<task>/<variant>/seed<S>.csv`` (one row per decision) and ``OUT/audit.json`` (the
counts per run and per task); prints the table. ``--vlm-free`` audits the VLM-free pass
(candidates = every cached prompt) instead; ``--greedy`` acts greedily over the mask (the pass
``eval.greedy_also`` adds, on the same layouts from the same random state: it is checked
against ``evals.csv`` where the run made that pass, and is a new measurement where it did not).
``--episodes N`` plays N layouts (files ``..._nN``); the run's own first ones are still checked.
"""

from __future__ import annotations

import argparse
import csv
import json
from collections import Counter
from pathlib import Path

import torch
from torchrl.envs.utils import ExplorationType

from sarl_torchrl.envs.oracle import plan_step
from sarl_torchrl.episodes import EpisodeCollector
from sarl_torchrl.recipes.critic_check import loaded_run
from sarl_torchrl.recipes.parts import EVAL_SEED_BASE
from sarl_torchrl.recipes.sarl import make_sarl_env, sarl_worker_transforms
from sarl_torchrl.recipes.services import Evaluator
from sarl_torchrl.transforms.oracle_prompt import ORACLE_PROMPT_KEY, OraclePrompt
from sarl_torchrl.transforms.prompt_space import CANDIDATE_SEPARATOR
from sarl_torchrl.transforms.vla import base_env_of
from sarl_torchrl.vla.base import prompts_from

CAUSES = ("not offered", "offered, not chosen", "chosen, VLA failed", "every decision advanced")
ORACLE_STEP_KEY = "oracle_step"


class OracleStep(OraclePrompt):
    """``OraclePrompt`` that also writes the index of the plan's step it sends (``"oracle_step"``)."""

    def _write(self, td):
        td = super()._write(td)
        td.set(ORACLE_STEP_KEY, torch.tensor([plan_step(self._sequence, base_env_of(self).unwrapped, self._t)]))
        return td

    def transform_observation_spec(self, observation_spec):
        from torchrl.data import Unbounded

        observation_spec = super().transform_observation_spec(observation_spec)
        observation_spec[ORACLE_STEP_KEY] = Unbounded(
            shape=(*observation_spec.shape, 1), dtype=torch.int64, device=observation_spec.device
        )
        return observation_spec


def audit_worker_transforms(cfg, base, vla, evaluation, on_base_step=None):
    """SARL's worker transforms, the prompt oracle (with its step index) in evaluation workers too."""
    ts = sarl_worker_transforms(cfg, base, vla, False, on_base_step)
    return [OracleStep(t.sequence_of) if isinstance(t, OraclePrompt) else t for t in ts]


def _text(value) -> str:
    return prompts_from(value, 1)[0]


def replay_last_evaluation(cfg, run, vlm_free: bool, greedy: bool = False) -> list[dict]:
    """The run's last evaluation pass again (or its greedy twin), one dict per decision: ``run`` is
    :func:`~sarl_torchrl.recipes.sarl.make_sarl_run`'s, its checkpoint loaded; the evaluation workers
    carry the oracle (:func:`audit_worker_transforms`), as :func:`~sarl_torchrl.recipes.sarl.evaluate_checkpoint` does otherwise."""
    before = run.vlm.num_calls
    run.catch_up(int(cfg.seed))  # the training reset the run evaluated after
    if run.progress.episode > 0 and run.vlm.num_calls == before:
        raise RuntimeError("the training reset made no VLM call: the replay would not start where the run's evaluation did")
    n = int(cfg.eval.num_evaluations)
    greedy = greedy or bool(cfg.eval.deterministic)
    rows: list[dict] = []
    evaluator = Evaluator(cfg, lambda: run.eval_workers(cfg, audit_worker_transforms), run.task.vla, [])
    with evaluator.isolated(run.progress.episode) as inner, run.cache.trial():
        env = make_sarl_env(cfg, inner, run.cache, run.vlm.fork(), run.task.base.instruction, vlm_free=vlm_free)
        cache = run.cache
        stream = EpisodeCollector(
            env,
            run.actor,
            base_seed=EVAL_SEED_BASE,
            exploration=ExplorationType.DETERMINISTIC if greedy else ExplorationType.RANDOM,
        )
        t_of: dict[int, int] = {}
        done_eps: set[int] = set()
        try:
            while len(done_eps) < n:
                with torch.no_grad():
                    batch, finished = stream.step()
                row = batch[0]
                ep = int(row.get("episode_index"))
                nxt = row.get("next")
                t = t_of.get(ep, 0)
                t_of[ep] = t + 1
                oracle = _text(row.get(ORACLE_PROMPT_KEY))
                step, step_after = int(row.get(ORACLE_STEP_KEY)), int(nxt.get(ORACLE_STEP_KEY))
                offered = _text(row.get("candidates")).split(CANDIDATE_SEPARATOR)
                probs = row.get("action_probs").reshape(-1)
                chosen = _text(nxt.get("prompt"))
                success = bool(nxt.get("success").all())
                if ep < n:
                    rows.append(
                        {
                            "eval_episode": ep,
                            "decision": t,
                            "oracle_step": step,
                            "oracle_prompt": oracle,
                            "chosen": chosen,
                            "oracle_offered": oracle in offered,
                            "chose_oracle": chosen == oracle,
                            "p_chosen": round(float(probs[int(row.get("action"))]), 4),
                            "p_oracle": round(float(probs[cache.index(oracle)]), 4) if oracle in cache else 0.0,
                            "advanced": step_after > step or success,
                            "oracle_step_after": step_after,
                            "reward": float(nxt.get("reward").sum()),
                            "success": success,
                            "done": bool(nxt.get("done").all()),
                            "candidates": " | ".join(offered),
                        }
                    )
                done_eps.update(f["episode_index"] for f in finished if f["episode_index"] < n)
        finally:
            stream.shutdown()
            evaluator.close()
    return rows


def by_episode(rows: list[dict]) -> dict[int, list[dict]]:
    """The decision rows of each evaluation episode, in order."""
    out: dict[int, list[dict]] = {}
    for r in rows:
        out.setdefault(r["eval_episode"], []).append(r)
    return out


def charge(rows: list[dict]) -> dict[int, str]:
    """Per failed episode, the cause of its first decision that did not advance (the module docstring)."""
    causes = {}
    for ep, decisions in by_episode(rows).items():
        if decisions[-1]["success"]:
            continue
        stuck = next((d for d in decisions if not d["advanced"]), None)
        if stuck is None:
            causes[ep] = CAUSES[3]
        elif not stuck["oracle_offered"]:
            causes[ep] = CAUSES[0]
        elif not stuck["chose_oracle"]:
            causes[ep] = CAUSES[1]
        else:
            causes[ep] = CAUSES[2]
    return causes


def check_against_evals_csv(run_dir: Path, rows: list[dict], after: int, label: str, missing_ok: bool = False) -> bool:
    """The replayed episodes must be the run's own: same prompts, same outcome, episode for episode.

    ``missing_ok``: a pass the run never made (a greedy replay of a run without ``eval.greedy_also``) is not checked (False)."""
    mine = by_episode(rows)
    with open(run_dir / "evals.csv", newline="") as f:
        logged = [r for r in csv.DictReader(f) if int(r["after_episode"]) == after and r.get("pass", "primary") == label]
    if not logged and missing_ok:
        return False
    if len(logged) > len(mine):
        raise RuntimeError(
            f"{run_dir}: evals.csv has {len(logged)} {label} episodes after episode {after}, the replay {len(mine)}"
        )
    for r in logged:  # with --episodes above the run's, the first ones are the run's (one env plays them in order)
        d = mine[int(r["eval_episode"])]
        prompts = [x["chosen"] for x in d]
        shown = " | ".join(prompts if len(set(prompts)) > 1 else prompts[:1])
        if shown != r["prompts"] or str(d[-1]["success"]) != r["success"]:
            raise RuntimeError(
                f"{run_dir}: eval episode {r['eval_episode']} replays as {shown!r} ({d[-1]['success']}), "
                f"evals.csv has {r['prompts']!r} ({r['success']})"
            )
    return True


def variant_of(summary: dict) -> str:
    cfg = summary["config"]
    return f"{cfg['outer_policy'].get('q_head', 'one_hot')}+{cfg['env']['reward_mode']}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("runs", type=Path, nargs="+")
    ap.add_argument("--vlm-free", action="store_true", help="audit the VLM-free pass (eval.vlm_free) instead")
    ap.add_argument("--greedy", action="store_true", help="act greedily over the mask (eval.greedy_also's pass)")
    ap.add_argument(
        "--episodes",
        type=int,
        default=None,
        help="evaluation layouts (default: the run's eval.num_evaluations; the run's own are checked)",
    )
    args = ap.parse_args()
    suffix = (
        ("_vlm_free" if args.vlm_free else "")
        + ("_greedy" if args.greedy else "")
        + (f"_n{args.episodes}" if args.episodes else "")
    )
    label = {(False, False): "primary", (True, False): "vlm_free", (False, True): "greedy", (True, True): "vlm_free_greedy"}[
        (args.vlm_free, args.greedy)
    ]  # the last: a pass no run makes
    report_path = args.out / f"audit{suffix}.json"
    report = json.loads(report_path.read_text()) if report_path.exists() else {"runs": {}}
    for run_dir in args.runs:
        summary = json.loads((run_dir / "summary.json").read_text())
        if summary.get("method") != "sarl":
            raise SystemExit(f"{run_dir} is a {summary.get('method')!r} run; this audits SARL runs")
        with loaded_run(run_dir) as (cfg, run):
            after = run.progress.episode
            if args.episodes:
                cfg.eval.num_evaluations = args.episodes
            rows = replay_last_evaluation(cfg, run, args.vlm_free, args.greedy)
        checked = check_against_evals_csv(run_dir, rows, after, label, missing_ok=args.greedy)
        causes = charge(rows)
        key = f"{summary['task']}/{variant_of(summary)}/seed{summary['seed']}"
        dest = args.out / f"{key}{suffix}.csv"
        dest.parent.mkdir(parents=True, exist_ok=True)
        with open(dest, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
        eps = len({r["eval_episode"] for r in rows})
        not_chosen = [r for r in rows if r["oracle_offered"] and not r["chose_oracle"] and not r["advanced"]]
        report["runs"][key] = {
            "run": str(run_dir),
            "after_episode": after,
            "pass": label,
            "episodes": eps,
            "checked_against_evals_csv": checked,
            "successes": eps - len(causes),
            "failures_by_cause": {c: sum(v == c for v in causes.values()) for c in CAUSES},
            "oracle_offered_share": round(sum(r["oracle_offered"] for r in rows) / len(rows), 3),
            "median_p_oracle_where_not_chosen": (
                sorted(r["p_oracle"] for r in not_chosen)[len(not_chosen) // 2] if not_chosen else None
            ),
            "stuck_decisions": dict(
                Counter(f"{r['decision']}: {r['oracle_prompt']} -> {r['chosen']}" for r in rows if not r["advanced"]).most_common(
                    8
                )
            ),
        }
        print(key, report["runs"][key]["successes"], "/", eps, report["runs"][key]["failures_by_cause"], flush=True)
    by_task: dict[str, Counter] = {}
    for key, r in report["runs"].items():
        task_variant = key.rsplit("/", 1)[0]
        by_task.setdefault(task_variant, Counter()).update(
            {"episodes": r["episodes"], "successes": r["successes"], **r["failures_by_cause"]}
        )
    report["by_task"] = {k: dict(v) for k, v in sorted(by_task.items())}
    report["command"] = (
        "python experiments/decision_audit/sarl_decision_audit.py OUT RUN_DIR ..."
        + (" --vlm-free" if args.vlm_free else "")
        + (" --greedy" if args.greedy else "")
        + (f" --episodes {args.episodes}" if args.episodes else "")
    )
    args.out.mkdir(parents=True, exist_ok=True)
    report_path.write_text(json.dumps(report, indent=1) + "\n")
    print("| task / head + reward | episodes | successes | " + " | ".join(CAUSES) + " |")
    print("|---|---|---|" + "---|" * len(CAUSES))
    for k, v in report["by_task"].items():
        print(f"| {k} | {v['episodes']} | {v['successes']} | " + " | ".join(str(v.get(c, 0)) for c in CAUSES) + " |")


if __name__ == "__main__":
    main()
