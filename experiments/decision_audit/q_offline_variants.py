"""Which Q-function generalises to unseen layouts? Variants retrained on one run's replay buffer, each scored by real episodes.

    python experiments/decision_audit/q_offline_variants.py OUT RUN_DIR [--variants ...] [--episodes 50] [--steps N]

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
  head=H           one_hot | prompt_embedding | prompt_grounded
  relational       object-object offsets as extra inputs (``outer_policy.state_features=relational``)
  dropout=P        ``sac.dropout_rate``
  noise=S          Gaussian noise of S metres on every position the Q-function reads (TCP, objects), per sample
  steps=N          N gradient steps instead of ``--steps``
  cql=A            a conservative term (discrete CQL): + A * mean over critics and batch of
                   ``T logsumexp_{l in mask(s)} Q(s, l)/T - Q(s, a)``, which pushes down the values of
                   the prompts offered in a stored state but not sent there (T = ``sac.softmax_temp``)
  pessimism=B      act on ``mean - B * std`` of the critics' Q instead of their mean (ensemble
                   pessimism; with ``run`` it re-scores the run's own critics, no retraining)

Writes ``OUT/<task>/<source variant>/seed<S>.json`` (one row per variant, with the command that made it) and prints the table.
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
from sarl_torchrl.objectives import SemanticSoftQLoss
from sarl_torchrl.recipes.critic_check import loaded_run
from sarl_torchrl.recipes.learners import SoftQLearner
from sarl_torchrl.recipes.parts import network_kwargs

sys.path.insert(0, str(Path(__file__).parent))
from sarl_decision_audit import CAUSES, charge, replay_last_evaluation, variant_of  # noqa: E402

POSITION_KEYS = (
    (("observation", "state"), ("next", "observation", "state")),
    (("observation", "objects"), ("next", "observation", "objects")),
)


def parse(variant: str, default_steps: int) -> dict:
    parts = variant.split("+")
    spec = {
        "name": variant,
        "head": None,
        "state_features": None,
        "dropout": None,
        "noise": 0.0,
        "steps": default_steps,
        "cql": 0.0,
        "pessimism": 0.0,
        "retrain": "run" not in parts,
    }
    for part in parts:
        key, _, value = part.partition("=")
        if key in ("base", "run") and not value:
            continue
        if key == "pessimism" and value:
            spec["pessimism"] = float(value)
            continue
        if not spec["retrain"]:
            raise SystemExit(f"{part!r} changes training; 'run' takes only pessimism=B")
        if key == "head" and value in ("one_hot", "prompt_embedding", "prompt_grounded"):
            spec["head"] = value
        elif key == "relational" and not value:
            spec["state_features"] = "relational"
        elif key in ("dropout", "noise", "cql") and value:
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


class ConservativeSoftQLoss(SemanticSoftQLoss):
    """SARL's loss plus the ``cql=A`` term (see the module docstring); the TD part is unchanged."""

    def __init__(self, *args, cql_weight: float, **kwargs):
        super().__init__(*args, **kwargs)
        self.cql_weight = float(cql_weight)

    def forward(self, tensordict):
        out = super().forward(tensordict)
        q = self.action_values(tensordict)  # [E, B, k] (a second pass)
        mask = tensordict.get(self.tensor_keys.action_mask).bool().unsqueeze(0).expand_as(q)
        t = self.softmax_temp
        lse = t * torch.logsumexp(torch.where(mask, q / t, torch.full_like(q, -torch.inf)), -1)
        a = tensordict.get(self.tensor_keys.action).long().reshape(1, -1, 1).expand(q.shape[0], -1, 1)
        gap = (lse - q.gather(-1, a).squeeze(-1)).mean()
        out["loss_qvalue"] = out["loss_qvalue"] + self.cql_weight * gap
        out["cql_gap"] = gap.detach()
        return out


def acting_values(loss: SemanticSoftQLoss, pessimism: float):
    """What the actor samples from: the critics' mean, or ``mean - B * std`` (in eval mode, as ``policy_values``)."""
    if pessimism == 0:
        return loss.policy_values

    @torch.no_grad()
    def values(td):
        with loss.eval_mode():
            q = loss.action_values(td)
        return q.mean(0) - pessimism * q.std(0)

    return values


def train_variant(cfg, run, spec: dict, seed: int) -> SemanticSoftQLoss:
    """A fresh Q-function trained on the run's buffer (its loss module, which holds the critics)."""
    torch.manual_seed(seed)
    sac = cfg.sac
    kw = network_kwargs(cfg, run.task.base)
    if spec["state_features"]:
        kw["state_features"] = spec["state_features"]
    if spec["dropout"] is not None:
        kw["dropout"] = spec["dropout"]
    head = spec["head"] or str(cfg.outer_policy.get("q_head", "one_hot"))
    encoder, qnet = make_semantic_q(
        int(cfg.outer_policy.action_dim),
        **kw,
        q_head=head,
        prompts=run.cache,
        object_names=getattr(run.task.base, "object_names", ()),
    )
    kw_learn = dict(
        num_qs=int(sac.num_qs),
        softmax_temp=float(sac.softmax_temp),
        gamma=run.task.gamma,
        critic_reduction=str(sac.critic_reduction),
        tau=float(sac.tau),
        lr=float(sac.critic_lr),
    )
    if spec["cql"]:
        kw_learn.update(loss_cls=ConservativeSoftQLoss, loss_kwargs={"cql_weight": spec["cql"]})
    learner = SoftQLearner(encoder, qnet, **kw_learn)
    data = run.rb[:].clone()
    n, bs = data.shape[0], int(sac.batch_size)
    gen = torch.Generator().manual_seed(seed)
    t0 = time.perf_counter()
    for step in range(spec["steps"]):
        batch = data[torch.randint(n, (bs,), generator=gen)]  # indexing with a tensor already copies
        learner.learn(jitter(batch, spec["noise"], gen))
        if (step + 1) % 2000 == 0:
            print(f"  {spec['name']}: {step + 1}/{spec['steps']} steps, {time.perf_counter() - t0:.0f} s", flush=True)
    return learner.loss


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
        with loaded_run(args.run_dir) as (cfg, run):
            cfg.eval.num_evaluations = args.episodes
            loss = train_variant(cfg, run, spec, args.seed) if spec["retrain"] else run.learner.loss
            run.actor = BoltzmannActor(acting_values(loss, spec["pessimism"]), float(cfg.sac.softmax_temp))
            rows = replay_last_evaluation(cfg, run, vlm_free=False)
        causes = charge(rows)
        eps = len({r["eval_episode"] for r in rows})
        report["rows"][variant] = {
            "steps": spec["steps"] if spec["retrain"] else int(summary["grad_steps"]),
            "episodes": eps,
            "success_rate": (eps - len(causes)) / eps,
            "failures_by_cause": {c: sum(v == c for v in causes.values()) for c in CAUSES},
            "seed": args.seed,
            "command": " ".join(
                [
                    "python",
                    "experiments/decision_audit/q_offline_variants.py",
                    str(args.out),
                    str(args.run_dir),
                    "--variants",
                    variant,
                    "--episodes",
                    str(args.episodes),
                    *(["--steps", str(args.steps)] if args.steps else []),
                ]
            ),
        }
        print(variant, json.dumps(report["rows"][variant]), flush=True)
        dest.parent.mkdir(parents=True, exist_ok=True)
        dest.write_text(json.dumps(report, indent=1) + "\n")
    print(f"\n{summary['task']}, buffer of {args.run_dir} ({summary['transitions']} transitions), {args.episodes} layouts")
    print("| variant | steps | success | " + " | ".join(CAUSES) + " |")
    print("|---|---|---|" + "---|" * len(CAUSES))
    for v, r in report["rows"].items():
        print(
            f"| {v} | {r['steps']} | {r['success_rate']:.0%} | "
            + " | ".join(str(r["failures_by_cause"][c]) for c in CAUSES)
            + " |"
        )


if __name__ == "__main__":
    main()
