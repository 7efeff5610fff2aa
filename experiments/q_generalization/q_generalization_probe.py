"""Does the semantic Q-function's first decision generalise to layouts it has not seen? (StackTower: green before blue.)

`python experiments/q_generalization/q_generalization_probe.py RUN_DIR [--steps N] [--variants ...]` (the run must keep its
checkpoint/). From the run's replay buffer, every 5th episode is held out; for each variant a fresh
Q-function (same sizes, loss, optimiser, batch, target update as the run) is trained on the other
episodes' transitions for N gradient steps, then read at the first state of every episode:

- share of first states where Q(blue) > Q(green) (the ensemble mean; blue first never stacks the tower),
  on the training episodes and on the held-out ones (layouts it never saw);
- mean |Q(s0, green) - return| on held-out episodes that opened with green (value error on unseen layouts);
- corr(Q(s0, green), return) on training episodes that opened with green (memorising each layout's outcome).

Variants: base (the run's settings), dropout=P, wd=W (Adam L2), relational (object-object offsets),
mc=B (target (1 - B) * soft TD(0) + B * the transition's observed discounted return-to-go).
Writes RUN_DIR/../q_generalization_probe.json beside printing the table.
"""

import argparse
import json
import sys
from pathlib import Path

import torch

from sarl_torchrl.modules.q_network import make_semantic_q
from sarl_torchrl.objectives import SemanticSoftQLoss
from sarl_torchrl.recipes.critic_check import episode_starts, loaded_run, returns_to_go
from sarl_torchrl.recipes.learners import SoftQLearner
from sarl_torchrl.recipes.parts import network_kwargs


class MCMixLoss(SemanticSoftQLoss):
    """The soft TD(0) target mixed with the observed return-to-go (``"rtg"`` in the batch)."""

    beta = 0.0

    def target(self, td, next_online=None):
        y, v = super().target(td, next_online)
        return (1 - self.beta) * y + self.beta * td.get("rtg").reshape(y.shape), v


ap = argparse.ArgumentParser()
ap.add_argument("run_dir", type=Path)
ap.add_argument("--steps", type=int, default=6000)
ap.add_argument("--variants", nargs="+", default=["base", "dropout=0.1", "wd=0.01", "relational"])
ap.add_argument("--seed", type=int, default=0)
args = ap.parse_args()

with loaded_run(args.run_dir) as (cfg, run):
    data, cache, kw, gamma = run.rb[:].clone(), list(run.cache), network_kwargs(cfg, run.task.base), run.task.gamma

n = data.shape[0]
done = data["next", "done"].reshape(n)
first = episode_starts(done)
episode = torch.cumsum(first.long(), 0) - 1
rtg = returns_to_go(data["next", "reward"], done, gamma).reshape(n)
data.set("rtg", rtg)
held = episode % 5 == 4
train_idx = torch.nonzero(~held).reshape(-1)
starts = torch.nonzero(first).reshape(-1)
g, b = cache.index("pick up the green cube"), cache.index("pick up the blue cube")
took_green = data["action"].reshape(n)[starts] == g
sac = cfg.sac
print(f"{n} transitions, {len(starts)} episodes ({int(held[starts].sum())} held out), {args.steps} steps per variant", flush=True)


def train(variant: str) -> dict:
    torch.manual_seed(args.seed)
    k = dict(kw)
    wd = 0.0
    if variant.startswith("dropout="):
        k["dropout"] = float(variant.split("=")[1])
    elif variant.startswith("wd="):
        wd = float(variant.split("=")[1])
    elif variant == "relational":
        k["state_features"] = "relational"
    elif variant.startswith("mc="):
        pass
    elif variant != "base":
        raise ValueError(variant)
    encoder, head = make_semantic_q(len(cache), **k)
    learner = SoftQLearner(
        encoder,
        head,
        num_qs=int(sac.num_qs),
        softmax_temp=float(sac.softmax_temp),
        gamma=gamma,
        critic_reduction=str(sac.critic_reduction),
        tau=float(sac.tau),
        lr=float(sac.critic_lr),
    )
    if variant.startswith("mc="):
        learner.loss.__class__ = MCMixLoss
        learner.loss.beta = float(variant.split("=")[1])
    for group in learner.optim.param_groups:
        group["weight_decay"] = wd
    gen = torch.Generator().manual_seed(args.seed)
    for step in range(args.steps):
        idx = train_idx[torch.randint(len(train_idx), (int(sac.batch_size),), generator=gen)]
        learner.learn(data[idx].clone())
        if (step + 1) % 1000 == 0:
            print(f"  {variant}: {step + 1}/{args.steps}", flush=True)
    q = learner.loss.policy_values(data[starts].clone())  # the ensemble mean, without dropout: [episodes, k]
    h = held[starts]
    blue_first = q[:, b] > q[:, g]
    err = (q[:, g] - rtg[starts]).abs()
    tg = ~h & took_green
    corr = torch.corrcoef(torch.stack([q[tg, g], rtg[starts][tg]]))[0, 1]
    return {
        "variant": variant,
        "blue_over_green_train": float(blue_first[~h].float().mean()),
        "blue_over_green_held_out": float(blue_first[h].float().mean()),
        "abs_err_green_held_out": float(err[h & took_green].mean()),
        "corr_q_return_train": float(corr),
    }


rows = []
for v in args.variants:
    rows.append(train(v))
    print(json.dumps(rows[-1]), flush=True)
print(
    "\n| variant | Q(blue)>Q(green), train first states | same, held-out layouts | |Q(s0,green) - return|, held-out | corr(Q, return), train |"
)
print("|---|---|---|---|---|")
for r in rows:
    print(
        f"| {r['variant']} | {r['blue_over_green_train']:.2f} | {r['blue_over_green_held_out']:.2f} | "
        f"{r['abs_err_green_held_out']:.2f} | {r['corr_q_return_train']:.2f} |"
    )
out = args.run_dir.parent / "q_generalization_probe.json"
out.write_text(
    json.dumps(
        {
            "command": " ".join(["python", "experiments/q_generalization/q_generalization_probe.py", *sys.argv[1:]]),
            "source_run": str(args.run_dir),
            "steps": args.steps,
            "rows": rows,
        },
        indent=2,
    )
    + "\n"
)
print("wrote", out)
