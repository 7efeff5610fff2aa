"""Which Q-function generalises to unseen layouts? Variants retrained on one run's replay buffer, each scored by real episodes.

    python scripts/q_offline_variants.py OUT RUN_DIR [--variants ...] [--episodes 50] [--steps N]

A full SARL run costs 15-50 minutes here and mixes two things: the data the policy collects and
how well the Q-function ranks prompts on layouts it never saw. This holds the data fixed. From a
finished run (its ``checkpoint/``: replay buffer, prompt cache, VLM state), each variant trains a
fresh Q-function offline on the run's whole buffer (same loss, optimiser, batch and target update
as the run, ``--steps`` gradient steps, by default as many as the run made), then plays the
evaluation layouts with it, VLM-gated, on the run's prompt cache and VLM state, from the same
random state for every variant (the replay of ``sarl_decision_audit.py``, with ``--episodes``
layouts instead of the run's 20). Each failure is charged as in that script.

Variants (join several with ``+``, e.g. ``head=one_hot+relational``):
  run              the run's own final Q-function (no retraining; with the run's 20 layouts it is its last evaluation)
  base             the run's settings
  head=H           one_hot | prompt_embedding
  relational       object-object offsets as extra inputs (``outer_policy.state_features=relational``)
  dropout=P        ``sac.dropout_rate``
  noise=S          Gaussian noise of S metres on every position the Q-function reads (TCP, objects), per sample
  steps=N          N gradient steps instead of ``--steps``

Writes ``OUT/<task>/<source variant>/seed<S>.json`` and prints the table.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch
from tensordict import TensorDictBase

from sarl_torchrl.modules.actor import BoltzmannActor
from sarl_torchrl.modules.q_network import make_semantic_q
from sarl_torchrl.recipes.critic_check import loaded_run
from sarl_torchrl.recipes.learners import SoftQLearner

sys.path.insert(0, str(Path(__file__).parent))
from sarl_decision_audit import CAUSES, AuditRun, charge, replay_last_evaluation, variant_of  # noqa: E402

POSITION_KEYS = ((("observation", "state"), ("next", "observation", "state")),
                 (("observation", "objects"), ("next", "observation", "objects")))


def parse(variant: str, default_steps: int) -> dict:
    spec = {"name": variant, "head": None, "state_features": None, "dropout": None, "noise": 0.0, "steps": default_steps,
            "retrain": variant != "run"}
    if variant == "run":
        return spec
    for part in variant.split("+"):
        key, _, value = part.partition("=")
        if key == "base":
            continue
        if key == "head" and value in ("one_hot", "prompt_embedding"):
            spec["head"] = value
        elif key == "relational" and not value:
            spec["state_features"] = "relational"
        elif key in ("dropout", "noise") and value:
            spec[key] = float(value)
        elif key == "steps" and value:
            spec["steps"] = int(value)
        else:
            raise SystemExit(f"unknown variant part {part!r} (see the module docstring)")
    return spec


def jitter(batch: TensorDictBase, sigma: float, gen: torch.Generator) -> TensorDictBase:
    """The batch with N(0, sigma) added to the TCP's and every object's position (the same draw for s and s')."""
    if sigma <= 0:
        return batch
    for now, nxt in POSITION_KEYS:
        x = batch.get(now)
        noise = torch.randn(*x.shape[:-1], 3, generator=gen) * sigma
        for key in (now, nxt):
            y = batch.get(key).clone()
            y[..., :3] += noise
            batch.set(key, y)
    return batch


def train_variant(run, spec: dict, seed: int) -> None:
    """A fresh Q-function trained on the run's buffer; the run then acts with it."""
    torch.manual_seed(seed)
    cfg, sac = run.cfg, run.cfg.sac
    kw = run.network_kwargs()
    if spec["state_features"]:
        kw["state_features"] = spec["state_features"]
    if spec["dropout"] is not None:
        kw["dropout"] = spec["dropout"]
    head = spec["head"] or str(cfg.outer_policy.get("q_head", "one_hot"))
    encoder, qnet = make_semantic_q(int(cfg.outer_policy.action_dim), **kw, q_head=head, prompts=lambda: run._q_prompts)
    learner = SoftQLearner(encoder, qnet, num_qs=int(sac.num_qs), softmax_temp=float(sac.softmax_temp), gamma=float(run.gamma),
                           critic_reduction=str(sac.critic_reduction), tau=float(sac.tau), lr=float(sac.critic_lr))
    data = run.rb[:].clone()
    n, bs = data.shape[0], int(sac.batch_size)
    gen = torch.Generator().manual_seed(seed)
    t0 = time.perf_counter()
    for step in range(spec["steps"]):
        batch = data[torch.randint(n, (bs,), generator=gen)]  # indexing with a tensor already copies
        learner.learn(jitter(batch, spec["noise"], gen))
        if (step + 1) % 2000 == 0:
            print(f"  {spec['name']}: {step + 1}/{spec['steps']} steps, {time.perf_counter() - t0:.0f} s", flush=True)
    run.actor = BoltzmannActor(learner.loss.policy_values, float(sac.softmax_temp))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--variants", nargs="+", default=["run", "base", "relational", "noise=0.005"])
    ap.add_argument("--episodes", type=int, default=50, help="evaluation layouts (the run's own: 7000000 + i)")
    ap.add_argument("--steps", type=int, default=None, help="gradient steps per variant (default: the run's)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    summary = json.loads((args.run_dir / "summary.json").read_text())
    dest = args.out / summary["task"] / variant_of(summary) / f"seed{summary['seed']}.json"
    report = json.loads(dest.read_text()) if dest.exists() else {"source_run": str(args.run_dir), "rows": {}}
    steps = args.steps or int(summary["grad_steps"])
    for variant in args.variants:
        spec = parse(variant, steps)
        with loaded_run(args.run_dir, AuditRun) as run:
            run.cfg.eval.num_evaluations = args.episodes
            if spec["retrain"]:
                train_variant(run, spec, args.seed)
            rows = replay_last_evaluation(run, vlm_free=False)
        causes = charge(rows)
        eps = len({r["eval_episode"] for r in rows})
        report["rows"][variant] = {"steps": spec["steps"] if spec["retrain"] else int(summary["grad_steps"]),
                                   "episodes": eps, "success_rate": (eps - len(causes)) / eps,
                                   "failures_by_cause": {c: sum(v == c for v in causes.values()) for c in CAUSES},
                                   "seed": args.seed}
        print(variant, json.dumps(report["rows"][variant]), flush=True)
        report["command"] = " ".join(["python", "scripts/q_offline_variants.py", *sys.argv[1:]])
        dest.parent.mkdir(parents=True, exist_ok=True)
        dest.write_text(json.dumps(report, indent=1) + "\n")
    print(f"\n{summary['task']}, buffer of {args.run_dir} ({summary['transitions']} transitions), {args.episodes} layouts")
    print("| variant | steps | success | " + " | ".join(CAUSES) + " |")
    print("|---|---|---|" + "---|" * len(CAUSES))
    for v, r in report["rows"].items():
        print(f"| {v} | {r['steps']} | {r['success_rate']:.0%} | " + " | ".join(str(r['failures_by_cause'][c]) for c in CAUSES) + " |")


if __name__ == "__main__":
    main()
