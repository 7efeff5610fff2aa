"""The launcher test's mini grid on a local Ray cluster of 1 and of 2 one-CPU worker nodes: wall time.

    python benchmarks/ray_grid.py [--workers 1 2]

For each worker count: a fresh cluster (``ray start`` head with no CPUs, then the workers, on
127.0.0.1, a token made for it), then ``sarl compare launcher=ray`` over the grid of
``tests/test_grid_launchers.py`` (2 tasks x {sarl, zero_shot}, SARL with SkillVLA for 2 episodes),
timed from the compare's start to its exit; the cluster's start-up is timed apart. Writes
``docs/results/shared_servers/ray_grid.json``. On a 2-core machine two workers are all the cores.
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from test_grid_launchers import _compare, _results  # noqa: E402  (the test's grid, one definition)

from sarl_torchrl.utils.local_server import free_port  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--out", default=str(ROOT / "docs/results/shared_servers/ray_grid.json"))
    args = ap.parse_args()
    ray = str(Path(sys.executable).parent / "ray")
    rows, results = [], {}
    for n in args.workers:
        temp = tempfile.mkdtemp(prefix="ray", dir="/tmp")
        token = Path(temp) / "token"
        token.write_text(secrets.token_hex(32))
        env = {**os.environ, "RAY_AUTH_TOKEN_PATH": str(token), "RAY_USAGE_STATS_ENABLED": "0"}
        port = free_port()
        common = ["--node-ip-address=127.0.0.1", "--disable-usage-stats"]
        t0 = time.perf_counter()
        try:
            head = [ray, "start", "--head", f"--port={port}", "--num-cpus=0", "--include-dashboard=false", f"--temp-dir={temp}"]
            subprocess.run([*head, *common], env=env, check=True, capture_output=True)
            for _ in range(n):
                subprocess.run(
                    [ray, "start", f"--address=127.0.0.1:{port}", "--num-cpus=1", *common],
                    env=env,
                    check=True,
                    capture_output=True,
                )
            up = time.perf_counter() - t0
            out = Path(temp) / "grid"
            t1 = time.perf_counter()
            subprocess.run(
                _compare(out, "launcher.name=ray", f"launcher.address=127.0.0.1:{port}"),
                cwd=ROOT,
                env=env,
                check=True,
                capture_output=True,
            )
            wall = time.perf_counter() - t1
            results[n] = _results(out)
        finally:
            subprocess.run([ray, "stop", "--force"], env=env, capture_output=True)
            shutil.rmtree(temp, ignore_errors=True)
        rows.append({"workers": n, "cluster_start_s": round(up, 1), "grid_wall_s": round(wall, 1)})
        print(json.dumps(rows[-1]), flush=True)
    same = len({json.dumps(r, sort_keys=True, default=str) for r in results.values()}) == 1
    for r in rows:
        r["over_one_worker"] = round(r["grid_wall_s"] / rows[0]["grid_wall_s"], 2)
    print("| Ray workers (1 CPU each) | cluster start s | grid wall s | vs 1 worker |\n|---|---|---|---|")
    for r in rows:
        print(f"| {r['workers']} | {r['cluster_start_s']} | {r['grid_wall_s']} | {r['over_one_worker']} |")
    print(f"results identical across worker counts: {same}")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(
        json.dumps({"command": "python " + " ".join(sys.argv), "rows": rows, "results_identical": same}, indent=2)
    )


if __name__ == "__main__":
    main()
