"""Per-query latency of FlowVLA over openpi's websocket protocol vs in-process, in one run.

    python benchmarks/vla_socket.py [--queries N] [--task ID]

Starts a real ``sarl serve-vla vla=flow`` process on 127.0.0.1, builds the same FlowVLA in this
process and an :class:`~sarl_torchrl.vla.openpi.OpenPIVLA` client, and times ``act`` on the same
observations (real resets of the task, one env), alternating the two so that machine load hits
both alike. Prints a table and, last, ``socket_over_in_process <ratio>``; writes
``benchmarks/results/vla_socket.json``. Answers are checked equal on the way.
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import torch


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--queries", type=int, default=100)
    ap.add_argument("--task", default="SARL-RightPlateAndBin-v3")
    args = ap.parse_args()
    torch.set_num_threads(1)
    from sarl_torchrl.envs.maniskill import ManiSkillEnv
    from sarl_torchrl.vla.flow import FlowVLA
    from sarl_torchrl.vla.openpi import OpenPIVLA

    port = _free_port()
    server = subprocess.Popen(
        [sys.executable, "-m", "sarl_torchrl.cli", "serve-vla", f"port={port}", "out=/tmp/sarl-vla-bench"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        for _ in range(240):
            try:
                urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=1)
                break
            except OSError:
                time.sleep(0.25)
        local, client = FlowVLA.load(noise_temperature=0.0), OpenPIVLA(port=port)
        env = ManiSkillEnv(args.task)
        obs = []
        for i in range(10):
            env.set_seed(i)
            td = env.reset()
            obs.append((td["observation", "state"][None], td["observation", "objects"][None]))
        env.close()
        prompt = ["pick up the red cube"]
        for s, o in obs[:3]:  # warm-up (the prompt encoder, the connection)
            local.act(s, o, prompt), client.act(s, o, prompt)
        t_local, t_socket = [], []
        for q in range(args.queries):
            s, o = obs[q % len(obs)]
            t0 = time.perf_counter()
            a = local.act(s, o, prompt)
            t1 = time.perf_counter()
            b = client.act(s, o, prompt)
            t2 = time.perf_counter()
            assert torch.equal(a, b), "the served FlowVLA answered differently"
            t_local.append((t1 - t0) * 1000)
            t_socket.append((t2 - t1) * 1000)
        server_ms = float(np.mean(client.server_infer_ms[-args.queries :]))
    finally:
        server.send_signal(signal.SIGINT)
        server.wait(timeout=30)
    res = {
        "queries": args.queries,
        "task": args.task,
        "in_process_ms": float(np.mean(t_local)),
        "socket_ms": float(np.mean(t_socket)),
        "socket_p95_ms": float(np.percentile(t_socket, 95)),
        "server_infer_ms": server_ms,
        "socket_over_in_process": float(np.mean(t_socket) / np.mean(t_local)),
        "threads": 1,
        "machine": "2 CPU cores (in-process, client and server share them)",
    }
    print(
        f"| path | mean ms per query |\n|---|---|\n| in-process FlowVLA | {res['in_process_ms']:.2f} |\n"
        f"| over the socket (round trip) | {res['socket_ms']:.2f} (p95 {res['socket_p95_ms']:.2f}) |\n"
        f"| of which the server's inference | {server_ms:.2f} |"
    )
    out = Path(__file__).parent / "results" / "vla_socket.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(res, indent=2) + "\n")
    print(f"socket_over_in_process {res['socket_over_in_process']:.3f}")


if __name__ == "__main__":
    main()
