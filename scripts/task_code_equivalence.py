"""Do two versions of the SARL-Bench task sources give the same episodes?

The evidence behind an entry of ``sarl_torchrl/envs/task_code.py``: the package at HEAD is run twice,
once as it is and once with ``sarl_torchrl/envs/tasks/`` taken from ``--old``, and each task's
prompt oracle (FlowVLA executing the task's atomic prompts, closed loop, so it reads the stage
flags) is evaluated on the same layouts. The two ``episodes.csv`` files (success, decisions, base
steps, return, prompts, and every stage flag, which is what the ``stage_progress`` reward reads)
must be identical, byte for byte.

    .venv/bin/python scripts/task_code_equivalence.py --old 4924814 --episodes 4

Writes ``docs/results/task_code_equivalence/<old>..<new>.json`` with the digests on both sides.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from tqdm import tqdm

from sarl_torchrl.envs.tasks import TASKS

ROOT = Path(__file__).resolve().parents[1]


def git(*args: str) -> str:
    return subprocess.check_output(["git", "-C", str(ROOT), *args], text=True).strip()


def tree_at(dest: Path, tasks_from: str) -> Path:
    """HEAD's package in ``dest``, with the task sources of commit ``tasks_from``."""
    subprocess.run(f"git -C {ROOT} archive HEAD sarl_torchrl | tar -x -C {dest}", shell=True, check=True)
    shutil.rmtree(dest / "sarl_torchrl/envs/tasks")
    subprocess.run(f"git -C {ROOT} archive {tasks_from} sarl_torchrl/envs/tasks | tar -x -C {dest}", shell=True, check=True)
    return dest


def run(tree: Path, task: str, episodes: int, out: Path) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    cmd = [
        sys.executable,
        "-m",
        "sarl_torchrl.cli",
        "eval",
        "method=prompt_oracle",
        f"task={task}",
        f"eval.num_evaluations={episodes}",
        f"out={out.resolve()}",
    ]
    # cwd=tree: `python -m` puts the working directory first on sys.path, ahead of PYTHONPATH
    done = subprocess.run(cmd, env=env, cwd=tree, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    if done.returncode:
        sys.exit(f"{' '.join(cmd)} (PYTHONPATH={tree}) failed:\n{done.stderr[-3000:]}")
    digest = json.loads((out / "run.json").read_text())["digests"]["task_code"]  # the eval's own manifest
    return {"episodes_csv": (out / "episodes.csv").read_text(), "task_code": digest}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", required=True, help="commit whose sarl_torchrl/envs/tasks/ is compared with HEAD's")
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--tasks", nargs="*", default=list(TASKS))
    args = ap.parse_args()
    if git("status", "--porcelain", "sarl_torchrl"):
        sys.exit("sarl_torchrl/ has uncommitted changes: commit them first (the check compares commits)")
    old, new = git("rev-parse", "--short", args.old), git("rev-parse", "--short", "HEAD")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        trees = {}
        for side, rev in (("old", old), ("new", new)):
            (Path(tmp) / side).mkdir()
            trees[side] = tree_at(Path(tmp) / side, rev)
        for task in tqdm(args.tasks, desc=f"prompt oracle, tasks of {old} vs {new}"):
            got = {side: run(tree, task, args.episodes, Path(tmp) / f"{side}-{task}") for side, tree in trees.items()}
            same = got["old"]["episodes_csv"] == got["new"]["episodes_csv"]
            rows.append(
                {
                    "task": task,
                    "identical": same,
                    "task_code_old": got["old"]["task_code"],
                    "task_code_new": got["new"]["task_code"],
                    "episodes_csv_old": got["old"]["episodes_csv"],
                    **({} if same else {"episodes_csv_new": got["new"]["episodes_csv"]}),
                }
            )
            tqdm.write(f"{task}: {'identical' if rows[-1]['identical'] else 'DIFFERENT'}")
    out = ROOT / "docs/results/task_code_equivalence" / f"{old}..{new}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(
        json.dumps(
            {
                "command": " ".join(["python", "scripts/task_code_equivalence.py", *sys.argv[1:]]),
                "old": old,
                "new": new,
                "episodes": args.episodes,
                "method": "prompt_oracle",
                "tasks": rows,
            },
            indent=1,
        )
        + "\n"
    )
    print(f"wrote {out}")
    sys.exit(0 if all(r["identical"] for r in rows) else 1)


if __name__ == "__main__":
    main()
