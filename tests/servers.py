"""Starting and stopping our real server processes (`sarl serve-vlm`, `sarl serve-vla`) on 127.0.0.1."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
import urllib.request
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def sarl_server(command: str, port: int, out: Path, healthy: bytes, *overrides: str, stop: int = signal.SIGINT):
    """`sarl <command> port=PORT out=OUT ...` as a process (cwd = the repo root), up once
    ``GET /healthz`` answers ``healthy``; yields the process; stopped with ``stop`` (SIGINT: so
    it writes its summary), and killed (an error) if it has not exited 30 s later."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "sarl_torchrl.cli", command, f"port={port}", f"out={out}", *overrides],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        for _ in range(240):
            if proc.poll() is not None:
                raise RuntimeError(f"{command} exited: {proc.stdout.read()[-2000:]}")
            try:
                if urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=1).read() == healthy:
                    break
            except OSError:
                time.sleep(0.25)
        else:
            raise RuntimeError(f"{command} did not come up")
        yield proc
    finally:
        proc.send_signal(stop)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            raise RuntimeError(f"{command} did not exit within 30 s of {signal.Signals(stop).name}") from None
