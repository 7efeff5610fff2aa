"""One `sarl serve-vla` (and one `sarl serve-vlm`) shared by 1, 2 and 4 concurrent runs: queries/s and latency.

    python benchmarks/shared_servers.py [--seconds 10] [--clients 1 2 4]

Starts a real ``sarl serve-vla vla=flow`` on 127.0.0.1 (``batch=false``, then ``batch=true``) and, for
each client count, that many client *processes* (each an :class:`~sarl_torchrl.vla.openpi.OpenPIVLA`,
as a grid's runs would hold one), querying back to back for ``--seconds`` with observations from real
resets of the task and noise drawn client-side (DSRL's extension: the answer depends on the
request only). Prints a table and writes ``docs/results/shared_servers/vla_server.json``. On a 2-core
machine the clients share the cores with the server, so the absolute numbers are this machine's;
the ratios between rows are what carries over.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

from sarl_torchrl.utils.local_server import free_port, sarl_server

ROOT = Path(__file__).resolve().parents[1]


def _client(port: int, obs: list, seconds: float, start: float, k: int, out: mp.Queue) -> None:
    torch.set_num_threads(1)
    from sarl_torchrl.vla.openpi import OpenPIVLA

    c = OpenPIVLA(port=port)
    g = torch.Generator().manual_seed(k)
    lat, i = [], 0
    while time.time() < start:
        time.sleep(0.001)
    while time.time() < start + seconds:
        s, o = obs[(i + k) % len(obs)]
        t = time.perf_counter()
        c.act(s, o, ["pick up the red cube"], noise=torch.randn(1, 10, 7, generator=g))
        lat.append((time.perf_counter() - t) * 1000)
        i += 1
    c.close()
    out.put(lat)


def _vlm_client(port: int, images: list, seconds: float, start: float, k: int, out: mp.Queue) -> None:
    torch.set_num_threads(1)
    from sarl_torchrl.vlm.chat import ChatVLM

    c = ChatVLM(model="sarl-vlm", base_url=f"http://127.0.0.1:{port}/v1", api_key_env=None, seed=k)
    lat, i = [], 0
    while time.time() < start:
        time.sleep(0.001)
    while time.time() < start + seconds:
        t = time.perf_counter()
        c.propose(images[(i + k) % len(images)], "put the red cube on the plate on the right and the blue cube in the bin", 4)
        lat.append((time.perf_counter() - t) * 1000)
        i += 1
    out.put(lat)


def _warm_up_vla(port: int, obs) -> None:
    """One query before the clock: a server's first answer pays its one-off start-up (~2.6 s here)."""
    from sarl_torchrl.vla.openpi import OpenPIVLA

    c = OpenPIVLA(port=port)
    c.act(*obs, ["pick up the red cube"], noise=torch.zeros(1, 10, 7))
    c.close()


def _warm_up_vlm(port: int, image) -> None:
    from sarl_torchrl.vlm.chat import ChatVLM

    ChatVLM(model="sarl-vlm", base_url=f"http://127.0.0.1:{port}/v1", api_key_env=None).propose(image, "warm up", 4)


def _rows(ctx, target, args, clients, seconds: float, extra: dict) -> list[dict]:
    rows = []
    for n in clients:
        q = ctx.Queue()
        start = time.time() + 8.0  # every client connected and imported before the clock starts
        procs = [ctx.Process(target=target, args=(*args, seconds, start, k, q)) for k in range(n)]
        for p in procs:
            p.start()
        lats = [q.get(timeout=seconds + 120) for _ in procs]
        for p in procs:
            p.join()
        all_ms = np.concatenate([np.asarray(x) for x in lats])
        rows.append(
            {
                **extra,
                "clients": n,
                "queries": int(all_ms.size),
                "queries_per_s": round(all_ms.size / seconds, 1),
                "latency_p50_ms": round(float(np.percentile(all_ms, 50)), 2),
                "latency_p95_ms": round(float(np.percentile(all_ms, 95)), 2),
            }
        )
        print(json.dumps(rows[-1]), flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--clients", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--task", default="SARL-RightPlateAndBin-v3")
    ap.add_argument("--out", default=str(ROOT / "docs/results/shared_servers/vla_server.json"))
    ap.add_argument("--vlm-out", default=str(ROOT / "docs/results/shared_servers/vlm_server.json"))
    ap.add_argument("--only", choices=["vla", "vlm", "both"], default="both")
    args = ap.parse_args()
    from sarl_torchrl.envs.maniskill import ManiSkillEnv

    env = ManiSkillEnv(args.task, image="on_demand", image_size=256)
    obs, images = [], []
    for i in range(8):
        env.set_seed(i)
        td = env.reset()
        obs.append((td["observation", "state"][None].clone(), td["observation", "objects"][None].clone()))
        images.append(env.render_image().clone())
    env.close()
    ctx = mp.get_context("spawn")
    if args.only in ("vlm", "both"):
        port = free_port()
        with sarl_server(
            "serve-vlm", port, Path("/tmp") / f"sarl-shared-vlm-{port}", None, cwd=ROOT, stdout=subprocess.DEVNULL, up_s=120
        ):
            _warm_up_vlm(port, images[0])
            vlm_rows = _rows(ctx, _vlm_client, (port, images), args.clients, args.seconds, {"server": "serve-vlm (ImageVLM)"})
        print("| clients | queries/s | p50 ms | p95 ms |\n|---|---|---|---|")
        for r in vlm_rows:
            print(f"| {r['clients']} | {r['queries_per_s']} | {r['latency_p50_ms']} | {r['latency_p95_ms']} |")
        Path(args.vlm_out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.vlm_out).write_text(
            json.dumps(
                {
                    "command": "python " + " ".join(sys.argv),
                    "seconds_per_row": args.seconds,
                    "task": args.task,
                    "vlm": "image",
                    "request": "propose, n=4, one 256-px image",
                    "rows": vlm_rows,
                },
                indent=2,
            )
        )
        if args.only == "vlm":
            return
    rows, mean_batch = [], None
    for batch in (False, True):
        port = free_port()
        out = Path("/tmp") / f"sarl-shared-vla-{port}"
        with sarl_server(
            "serve-vla", port, out, None, f"batch={str(batch).lower()}", cwd=ROOT, stdout=subprocess.DEVNULL, up_s=120
        ):
            _warm_up_vla(port, obs[0])
            rows += _rows(ctx, _client, (port, obs), args.clients, args.seconds, {"batch": batch})
        summary = json.loads((out / "summary.json").read_text())
        if batch:  # over every row of the batched server
            mean_batch = round(summary["batched_requests"] / max(1, summary["batches"]), 2)
    base = {r["clients"]: r["queries_per_s"] for r in rows if not r["batch"]}
    for r in rows:
        r["queries_per_s_over_one_client_unbatched"] = round(r["queries_per_s"] / base[1], 2) if 1 in base else None
    print("| batch | clients | queries/s | p50 ms | p95 ms | q/s vs 1 client, one at a time |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['batch']} | {r['clients']} | {r['queries_per_s']} | {r['latency_p50_ms']} | {r['latency_p95_ms']} | "
            f"{r['queries_per_s_over_one_client_unbatched']} |"
        )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(
        json.dumps(
            {
                "command": "python " + " ".join(sys.argv),
                "seconds_per_row": args.seconds,
                "task": args.task,
                "vla": "flow (default checkpoint)",
                "rows": rows,
                "batched_server_mean_batch": mean_batch,
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
