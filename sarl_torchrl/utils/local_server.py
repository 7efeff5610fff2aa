"""Our servers (`sarl serve-vla`, `serve-vlm`, `console`) as processes on 127.0.0.1, for scripts, benchmarks and tests.

:func:`free_port` picks a port nobody listens on; :func:`sarl_server` starts ``sarl <command> port=PORT
out=OUT ...`` in ``cwd`` (default: the working directory), waits until ``GET /healthz`` answers (``healthy``:
the exact body, or None for any answer), yields the process, and stops it with ``stop`` (SIGINT, so it writes
its summary); a server that exits before it is up, is not up in ``up_s``, or has not exited 30 s after the
stop is an error.
"""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
import urllib.request
from contextlib import contextmanager
from pathlib import Path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def sarl_server(
    command: str,
    port: int,
    out: Path,
    healthy: bytes | None,
    *overrides: str,
    stop: int = signal.SIGINT,
    cwd: Path | None = None,
    stdout=subprocess.PIPE,
    up_s: float = 60.0,
):
    proc = subprocess.Popen(
        [sys.executable, "-m", "sarl_torchrl.cli", command, f"port={port}", f"out={out}", *overrides],
        cwd=cwd,
        stdout=stdout,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        for _ in range(int(up_s / 0.25)):
            if proc.poll() is not None:
                raise RuntimeError(f"{command} exited: {proc.stdout.read()[-2000:] if proc.stdout else proc.returncode}")
            try:
                body = urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=1).read()
                if healthy is None or body == healthy:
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
