"""Does a trained DSRL / Residual RL critic rank actions by what they actually earned?

A learning curve that falls (the steering baselines on PlaceCube) says nothing about why. This
reads a finished run's checkpoint (learner and replay buffer), and compares the critics' soft
Q-values on the stored transitions with the discounted returns those transitions really got.
It also estimates how much of Q is the entropy bonus SAC backs up (``alpha * H / (1 - gamma)``):
when that dwarfs the task's returns, the critics' errors on it can swamp the reward signal.
And it asks the critics which they prefer in each stored state: the actor's mode (what
evaluation sends) or the neutral action that leaves the VLA alone (zero noise for DSRL, which
is FlowVLA's temperature-0 output; zero correction for Residual RL). If they prefer the actor's
mode while it evaluates worse than the VLA alone, the critics overrate the actor's actions;
the L2 distance from the stored actions to the neutral one says whether they ever saw it.

    python scripts/critic_check.py RUN_DIR     # writes RUN_DIR/critic_check.json
"""

from __future__ import annotations

import contextlib
import json
import tempfile
from pathlib import Path

import torch
from tensordict import TensorDictBase
from torchrl.objectives.value.functional import reward2go

from ..transforms.noise import neutral_action
from ..utils.run_dir import atomic_write_json
from .methods import rebuild


def returns_to_go(reward: torch.Tensor, done: torch.Tensor, gamma: float) -> torch.Tensor:
    """Discounted return from each transition to its episode's end (transitions in time order)."""
    return reward2go(reward.reshape(-1, 1).float(), done.reshape(-1, 1).bool(), gamma).reshape(-1)


def episode_starts(done: torch.Tensor) -> torch.Tensor:
    """Mask of each episode's first transition (the one after a done, and the very first)."""
    done = done.reshape(-1).bool()
    first = torch.ones_like(done)
    first[1:] = done[:-1]
    return first


def _corr(a: torch.Tensor, b: torch.Tensor) -> float | None:
    if a.numel() < 3 or float(a.std()) == 0.0 or float(b.std()) == 0.0:
        return None
    return float(torch.corrcoef(torch.stack([a.float(), b.float()]))[0, 1])


def ensemble_q(loss, td: TensorDictBase) -> torch.Tensor:
    """Every critic's Q on ``td``'s (observation, action): (num_qs, n)."""
    qs = []
    with torch.no_grad():
        for params in loss.qvalue_network_params.unbind(0):
            with params.to_module(loss.qvalue_network):
                qs.append(loss.qvalue_network(td.clone())["state_action_value"].reshape(-1))
    return torch.stack(qs)


def check(loss, actor, data: TensorDictBase, gamma: float, samples: int = 16, neutral: float | None = 0.0) -> dict:
    """The report for one run: ``data`` is the replay buffer's transitions in insertion order.

    ``neutral``: the SAC action that leaves the VLA's own output unchanged (None: skip that part).
    """
    n = data.shape[0]
    done = data["next", "done"].reshape(n)
    rtg = returns_to_go(data["next", "reward"], done, gamma)
    first = episode_starts(done)
    q = ensemble_q(loss, data)
    qmin = q.min(0).values
    with torch.no_grad():
        dist = actor.get_dist(data.clone())
        a = dist.rsample((samples,))
        neg_logp = -dist.log_prob(a)  # (samples, n)
        mode = dist.deterministic_sample
    alpha = float(loss.log_alpha.detach().exp())
    entropy = float(neg_logp.mean())
    ep_return = returns_to_go(data["next", "reward"], done, 1.0)[first]
    return {
        "transitions": n,
        "episodes": int(first.sum()),
        "gamma": gamma,
        "alpha": alpha,
        "q_min_mean": float(qmin.mean()),
        "q_ensemble_std_mean": float(q.std(0).mean()),
        "return_to_go_mean": float(rtg.mean()),
        "return_to_go_max": float(rtg.max()),
        "episode_return_mean": float(ep_return.mean()),
        "policy_entropy_estimate": entropy,
        # what the backed-up entropy alone adds to Q if alpha and the entropy stayed where they are now
        "entropy_bonus_in_q_estimate": alpha * entropy / (1.0 - gamma),
        "corr_q_vs_return_to_go": _corr(qmin, rtg),
        "corr_q_vs_return_to_go_first_decisions": _corr(qmin[first], rtg[first]),
        "actor_mode_abs_mean": float(mode.abs().mean()),
        **(_mode_vs_neutral(loss, data, mode, neutral) if neutral is not None else {}),
    }


def _mode_vs_neutral(loss, data: TensorDictBase, mode: torch.Tensor, neutral: float) -> dict:
    key = loss.tensor_keys.action
    # shallow copies with the action swapped: ensemble_q makes its own deep copy per critic
    q_mode = ensemble_q(loss, data.clone(False).set(key, mode)).min(0).values
    q_neutral = ensemble_q(loss, data.clone(False).set(key, torch.full_like(mode, neutral))).min(0).values
    # how close the data came to the neutral action: critics only know what they were shown
    stored = (data[key] - neutral).norm(dim=-1)
    return {
        "neutral_action": neutral,
        "q_min_at_actor_mode_mean": float(q_mode.mean()),
        "q_min_at_neutral_action_mean": float(q_neutral.mean()),
        "fraction_of_states_preferring_actor_mode": float((q_mode > q_neutral).float().mean()),
        "stored_action_distance_to_neutral_min": float(stored.min()),
        "stored_action_distance_to_neutral_mean": float(stored.mean()),
        "actor_mode_distance_to_neutral_mean": float((mode - neutral).norm(dim=-1).mean()),
    }


@contextlib.contextmanager
def loaded_run(run_dir: Path):
    """A training run rebuilt with its last checkpoint, buffer included (:func:`~.methods.rebuild`), writing
    into a scratch directory: ``(cfg, run)``; its env is closed after."""
    with tempfile.TemporaryDirectory() as scratch:
        cfg, _, run = rebuild(run_dir, Path(scratch), buffer=True)
        try:
            yield cfg, run
        finally:
            run.env.close()


def check_run(run_dir: Path) -> dict:
    """Rebuild a finished steering run from its summary, load its checkpoint, write critic_check.json."""
    from .steering import METHODS

    run_dir = Path(run_dir)
    summary = json.loads((run_dir / "summary.json").read_text())
    if summary.get("method") not in METHODS:
        raise ValueError(f"{run_dir} is a {summary.get('method')!r} run; the critic check reads dsrl / residual runs")
    with loaded_run(run_dir) as (cfg, run):
        report = {
            "run": str(run_dir),
            "task": summary["task"],
            "method": summary["method"],
            "seed": summary["seed"],
            "final_success_rate": summary["final_success_rate"],
            **check(run.learner.loss, run.actor, run.rb[:], run.task.gamma, neutral=neutral_action(cfg.sac.action_range)),
        }
    atomic_write_json(run_dir / "critic_check.json", report)
    return report
