"""A scripted operator: records demonstrations through `sarl console`'s HTTP API, as a person would.

    python scripts/record_demos.py --task SARL-StackTower-v2 --demos 3 --out DIR [console overrides ...]

Starts a real ``sarl console`` process on 127.0.0.1 (``out=DIR``), turns recording on and, layout after
layout, sends the prompt oracle's prompts for what it sees: the operator's eyes are a copy of the
simulator laid out from the same seed (``DEMO_SEED_BASE + episode``, the console's layout; the console
itself exposes no simulator state), its plan's prompts sent in order (open loop: the operator does not
re-send a step it saw fail). An attempt that ends without success is labelled a failure (a retry,
counted) and the next layout comes; once ``--demos`` successes are recorded it saves them to
``DIR/demos`` (what ``train.demos=DIR/demos`` reads) and writes ``DIR/record.json`` (attempts,
successes, retries, prompts sent). Progress on stderr.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _call(base: str, path: str, data: dict | None = None, timeout: float = 600) -> dict:
    from sarl_torchrl.console.client import call

    status, reply = call(base, path, data, timeout)
    if status != 200:
        raise RuntimeError(f"{path}: {status} {reply}")
    return reply


class OperatorsEyes:
    """What the operator sees of layout ``episode``: a copy of the sim laid out from the console's seed, and the
    prompt oracle's sequence for it (open loop: a closed-loop plan's prompts in order)."""

    def __init__(self, task: str):
        from sarl_torchrl.envs.maniskill import ManiSkillEnv
        from sarl_torchrl.envs.oracle import prompt_oracle

        self.plan = prompt_oracle(task)
        if self.plan is None:
            raise SystemExit(f"{task} has no prompt oracle: a scripted operator cannot record it")
        self.env = ManiSkillEnv(task)

    def prompts(self, episode: int) -> list[str]:
        from sarl_torchrl.envs.oracle import oracle_prompts
        from sarl_torchrl.recipes.parts import DEMO_SEED_BASE

        self.env.set_seed(DEMO_SEED_BASE + episode)
        self.env.reset()
        return oracle_prompts(list(self.plan(self.env.unwrapped)))

    def close(self) -> None:
        self.env.close()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--task", required=True)
    ap.add_argument("--demos", type=int, default=3)
    ap.add_argument("--max-attempts", type=int, default=12)
    ap.add_argument("--out", required=True)
    ap.add_argument("overrides", nargs="*", help="sarl console overrides (vla=..., env.observation=camera, ...)")
    args = ap.parse_args()
    out = Path(args.out).resolve()
    if (out / "record.json").exists():
        print(f"{out / 'record.json'} exists: kept", file=sys.stderr)
        return
    from sarl_torchrl.utils.local_server import free_port, sarl_server

    port = free_port()
    base = f"http://127.0.0.1:{port}"
    out.mkdir(parents=True, exist_ok=True)
    console = [f"task={args.task}", *args.overrides]
    eyes = OperatorsEyes(args.task)
    t0 = time.perf_counter()
    with (
        (out / "console.log").open("w") as log,
        sarl_server("console", port, out, b"ok", *console, cwd=ROOT, stdout=log, up_s=600),
    ):
        _call(base, "/api/record", {"on": True})
        attempts = []
        while sum(a["success"] for a in attempts) < args.demos:
            if len(attempts) >= args.max_attempts:
                raise SystemExit(
                    f"{args.task}: {len(attempts)} attempts, {sum(a['success'] for a in attempts)} successes; giving up"
                )
            s = _call(base, "/api/state")
            episode, prompts, success = s["episode"], eyes.prompts(s["episode"]), False
            for p in prompts:
                s = _call(base, "/api/prompt", {"text": p})
                success = bool(s["decisions"][-1]["success"])  # what the operator sees happen
                if s["env_ended"]:
                    break
            s = _call(base, "/api/label", {"success": success})
            attempts.append({"episode": episode, "success": success, "prompts": prompts})
            print(
                f"{args.task}: layout {episode} {'success' if success else 'failure (a retry)'}; {s['recorded_successes']}/{args.demos}",
                file=sys.stderr,
                flush=True,
            )
        saved = _call(base, "/api/save", {"path": "demos"})
        record = {
            "command": "python " + " ".join([Path(sys.argv[0]).as_posix(), *sys.argv[1:]]),
            "task": args.task,
            "console": ["console", f"port={port}", f"out={out}", *console],
            "demos": args.demos,
            "attempts": len(attempts),
            "successes": sum(a["success"] for a in attempts),
            "retries": saved["retries"],
            "saved_to": saved["saved_to"],
            "episodes": attempts,
            "wall_time_s": round(time.perf_counter() - t0, 1),
        }
        (out / "record.json").write_text(json.dumps(record, indent=2))
        print(json.dumps({k: record[k] for k in ("task", "attempts", "successes", "retries", "wall_time_s")}))
    eyes.close()


if __name__ == "__main__":
    main()
