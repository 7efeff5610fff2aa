"""Kill a short run with SIGKILL at seeded random moments, resume it each time, and check that it
ends exactly where an uninterrupted run of the same seed ends.

    python scripts/chaos_resume.py --out DIR [--methods sarl dsrl] [--kills 5] [--seed 0] [--small]

For each method: one uninterrupted reference run, then a chaos run that is killed ``--kills`` times
(``SARL_KILL_AT``, :mod:`sarl_torchrl.utils.failpoints`) - during a training episode, during
gradient steps, inside a checkpoint write, during an evaluation, in a seeded order, each at a seeded
random hit of that place among those left after the checkpoint it resumes from, so the kills
spread over the run - and resumed with ``resume=true`` after each kill. Then it compares the
two runs' ``summary.json`` (all but wall time and the resumed flag), evaluation curve,
``episodes.csv``, ``evals.csv``, replay buffer, learner parameters and prompt cache. Writes
``DIR/chaos_report.json``; exits 1 if anything differs or a planned kill did not happen.
``--small`` is `make test`'s version (SARL only, shorter run, four kills: each place once).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import random
import signal
import subprocess
import sys
from pathlib import Path

import torch

PHASES = ("episode", "grad_step", "checkpoint_write", "evaluation")
COMMON = [
    "task=SARL-PlaceCubeOnPlate-v2",
    "seed=3",
    "train.learning_starts=2",
    "train.multi_grad_step=2",
    "train.offline_multi_grad_step=1",
    "sac.num_qs=2",
    "sac.batch_size=8",
    "logger.wandb=false",
    "threads=1",
    "video.enabled=false",
    "train.checkpoint_every=2",
    "eval.eval_every=3",
    "eval.num_evaluations=2",
]
METHOD_ARGS = {"sarl": ["method=sarl", "vla=skill", "eval.greedy_also=true"], "dsrl": ["method=dsrl", "vla=flow"]}
UNCOMPARED = ("wall_time_s", "resumed")


def _train(args: list[str], out: Path, kill_at: str | None = None) -> int:
    env = {k: v for k, v in os.environ.items() if k != "SARL_KILL_AT"}
    if kill_at:
        env["SARL_KILL_AT"] = kill_at
    cmd = [sys.executable, "-m", "sarl_torchrl.cli", "train", *args, f"out={out}"]
    with open(out.parent / f"{out.name}.log", "a") as log:
        return subprocess.run(cmd, env=env, stdout=log, stderr=subprocess.STDOUT).returncode


def _rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with open(path) as f:
        return list(csv.DictReader(f))


def remaining(run: Path, place: str, after: int, checkpoint_every: int) -> int:
    """How often an uninterrupted run passes ``place`` after episode ``after`` (from its outputs):
    what a process resumed from the checkpoint at ``after`` will pass."""
    s = json.loads((run / "summary.json").read_text())
    n, rows = s["episodes"], _rows(run / "episodes.csv")
    if place == "episode":
        return sum(int(r["decisions"]) for r in rows if int(r["episode"]) > after)
    if place == "grad_step":
        return s["grad_steps"] - (int(rows[after - 1]["grad_steps"]) if after else 0)
    if place == "checkpoint_write":
        return sum(1 for e in range(after + 1, n + 1) if e % checkpoint_every == 0 or e == n)
    if place == "evaluation":
        return sum(int(r["decisions"]) for r in _rows(run / "evals.csv") if int(r["after_episode"]) > after)
    raise ValueError(place)


def places(rng: random.Random, kills: int) -> list[str]:
    """Every place once in a seeded order (as far as ``kills`` goes), then seeded places."""
    order = list(PHASES)
    rng.shuffle(order)
    return (order + [rng.choice(PHASES) for _ in range(max(0, kills - len(order)))])[:kills]


def compare(ref: Path, run: Path) -> dict[str, bool]:
    a, b = (json.loads((d / "summary.json").read_text()) for d in (ref, run))
    strip = lambda s: {k: v for k, v in s.items() if k not in UNCOMPARED and k != "config"}  # noqa: E731
    sa, sb = (torch.load(d / "checkpoint" / "state.pt", weights_only=True) for d in (ref, run))
    buf_a, buf_b = sa["buffer"]["state"]["_storage"]["_storage"], sb["buffer"]["state"]["_storage"]["_storage"]
    n = sa["buffer_len"]
    fa, fb = _leaves(buf_a), _leaves(buf_b)
    same_buffer = (
        n == sb["buffer_len"]
        and fa.keys() == fb.keys()
        and all(torch.equal(fa[k][:n], fb[k][:n]) for k in fa)
        and sa["buffer"]["texts"] == sb["buffer"]["texts"]
    )
    la, lb = sa["learner"]["loss"], sb["learner"]["loss"]
    return {
        "summary": strip(a) == strip(b),
        "evaluation_curve": a["evals"] == b["evals"],
        "episodes_csv": _rows(ref / "episodes.csv") == _rows(run / "episodes.csv"),
        "evals_csv": _rows(ref / "evals.csv") == _rows(run / "evals.csv"),
        "replay_buffer": bool(same_buffer),
        "learner_parameters": la.keys() == lb.keys() and all(torch.equal(la[k], lb[k]) for k in la),
        "prompt_cache": a.get("prompt_cache") == b.get("prompt_cache"),
    }


def chaos(method: str, out: Path, kills: int, seed: int, episodes: int) -> dict:
    args = [*COMMON, *METHOD_ARGS[method], f"train.num_episodes={episodes}"]
    ref, run = out / method / "reference", out / method / "chaos"
    for d in (ref, run):
        if d.exists():
            raise SystemExit(f"{d} exists: give a fresh --out")
        d.parent.mkdir(parents=True, exist_ok=True)
    if _train(args, ref) != 0:
        raise SystemExit(f"reference run failed: see {ref}.log")
    rng = random.Random(f"{seed}-{method}")
    done = []
    for i, place in enumerate(places(rng, kills)):
        after = _checkpoint_episode(run) or 0
        left = remaining(ref, place, after, 2)
        if left < 1:
            done.append(
                {
                    "place": place,
                    "hit": None,
                    "killed": False,
                    "exit": None,
                    "checkpoint_episode": after,
                    "why": "the run passes this place no more",
                }
            )
            break
        # Spread the kills over the run: a hit within this kill's share of what is left.
        n = rng.randint(1, max(1, left // (kills - i)))
        rc = _train([*args, f"resume={'true' if i else 'false'}"], run, kill_at=f"{place}:{n}")
        done.append(
            {
                "place": place,
                "hit": n,
                "of": left,
                "killed": rc == -signal.SIGKILL,
                "exit": rc,
                "resumed_from_episode": after,
                "checkpoint_episode": _checkpoint_episode(run),
            }
        )
        print(
            f"{method}: kill {i + 1}/{kills} at {place} hit {n} of {left} (resumed from episode {after}): "
            f"{'killed' if rc == -signal.SIGKILL else f'exit {rc}'}, checkpoint now at episode "
            f"{done[-1]['checkpoint_episode']}",
            flush=True,
        )
        if rc != -signal.SIGKILL:
            break
    rc = _train([*args, "resume=true"], run)
    if rc != 0:
        raise SystemExit(f"the final resume failed (exit {rc}): see {run}.log")
    equal = compare(ref, run)
    return {
        "method": method,
        "args": args,
        "kills": done,
        "equal": equal,
        "ok": all(equal.values()) and len(done) == kills and all(k["killed"] for k in done),
    }


def _leaves(d, prefix=()) -> dict:
    """The tensors of a nested dict, by key path."""
    if isinstance(d, torch.Tensor):
        return {prefix: d}
    if not isinstance(d, dict):
        return {}
    return {k: v for key, sub in d.items() for k, v in _leaves(sub, (*prefix, key)).items()}


def _checkpoint_episode(run: Path) -> int | None:
    p = run / "checkpoint" / "state.pt"
    return None if not p.exists() else int(torch.load(p, weights_only=True)["progress"]["episode"])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--methods", nargs="+", default=["sarl", "dsrl"], choices=sorted(METHOD_ARGS))
    ap.add_argument("--kills", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--episodes", type=int, default=6)
    ap.add_argument("--small", action="store_true", help="make test's version: sarl, 4 episodes, 4 kills (each place once)")
    a = ap.parse_args(argv)
    methods, kills, episodes = (["sarl"], len(PHASES), 4) if a.small else (a.methods, a.kills, a.episodes)
    reports = [chaos(m, a.out, kills, a.seed, episodes) for m in methods]
    report = {
        "command": "python scripts/chaos_resume.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "runs": reports,
        "ok": all(r["ok"] for r in reports),
    }
    (a.out / "chaos_report.json").write_text(json.dumps(report, indent=2) + "\n")
    for r in reports:
        print(
            f"{r['method']}: {len(r['kills'])} kills "
            f"({', '.join(k['place'] + ':' + str(k['hit']) for k in r['kills'])}); equal: "
            + ", ".join(f"{k} {'yes' if v else 'NO'}" for k, v in r["equal"].items())
        )
    print("chaos_resume:", "identical to the uninterrupted runs" if report["ok"] else "MISMATCH")
    return 0 if report["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
