"""What a finished SARL run's Q-function says at the first decision of every stored episode (StackTower: green vs blue first).

`python experiments/q_generalization/sarl_first_decision_q.py RUN_DIR` (the run must keep its checkpoint/). Prints, per
episode, the prompt taken, its discounted return and Q(green) / Q(blue), then how often Q prefers
blue, by the ensemble mean, min and mean - std.
"""

import sys
from pathlib import Path

import torch

from sarl_torchrl.recipes.critic_check import episode_starts, loaded_run, returns_to_go

run_dir = Path(sys.argv[1])
with loaded_run(run_dir) as (cfg, run):
    data = run.rb[:]
    n = data.shape[0]
    cache = list(run.cache)
    done = data["next", "done"].reshape(n)
    first = episode_starts(done)
    rtg = returns_to_go(data["next", "reward"], done, run.task.gamma)
    with torch.no_grad():
        q = run.learner.loss.action_values(data.clone()).mean(0)  # [n, k]
    mask = data["action_mask"].bool()
    idx = torch.nonzero(first).reshape(-1)
    g = cache.index("pick up the green cube")
    b = cache.index("pick up the blue cube")
    print("gamma", run.task.gamma, "transitions", n, "episodes", len(idx))
    rows = []
    for i in idx.tolist():
        a = int(data["action"][i])
        cand = [cache[j] for j in torch.nonzero(mask[i]).reshape(-1).tolist()]
        rows.append(
            (
                i,
                cache[a],
                round(float(rtg[i]), 2),
                round(float(q[i, g]), 2),
                round(float(q[i, b]), 2),
                bool(mask[i, g]),
                bool(mask[i, b]),
            )
        )
    for r in rows[-30:]:
        print(r)
    qg, qb = q[idx, g], q[idx, b]
    print(
        "mean Q(green) %.3f  Q(blue) %.3f  share of first states with Q(blue) > Q(green): %.2f"
        % (qg.mean(), qb.mean(), float((qb > qg).float().mean()))
    )
    for name, j in (("green", g), ("blue", b)):
        took = torch.tensor([int(data["action"][i]) == j for i in idx.tolist()])
        print(name, "taken", int(took.sum()), "mean rtg when taken %.3f" % float(rtg[idx][took].mean()) if took.any() else "")

    with torch.no_grad():
        qa = run.learner.loss.action_values(data.clone())  # [E, n, k]
    for name, j in (("green", g), ("blue", b)):
        qe = qa[:, idx, j]
        print(
            name,
            "ensemble mean %.3f std %.3f min %.3f" % (float(qe.mean()), float(qe.std(0).mean()), float(qe.min(0).values.mean())),
        )
    qmin = qa[:, idx].min(0).values
    print("share with min-Q(blue) > min-Q(green): %.2f" % float((qmin[:, b] > qmin[:, g]).float().mean()))
    lcb = qa[:, idx].mean(0) - qa[:, idx].std(0)
    print("share with LCB(blue) > LCB(green): %.2f" % float((lcb[:, b] > lcb[:, g]).float().mean()))
