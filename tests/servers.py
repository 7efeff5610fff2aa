"""Starting and stopping our real server processes (`sarl serve-vlm`, `sarl serve-vla`, `sarl console`) on 127.0.0.1:
the package's :mod:`sarl_torchrl.utils.local_server`, run from the repo root (so `examples/` and `tests/` import)."""

from __future__ import annotations

import signal
from pathlib import Path

from sarl_torchrl.utils.local_server import free_port
from sarl_torchrl.utils.local_server import sarl_server as _sarl_server

ROOT = Path(__file__).resolve().parents[1]
__all__ = ["ROOT", "free_port", "sarl_server"]


def sarl_server(command: str, port: int, out: Path, healthy: bytes, *overrides: str, stop: int = signal.SIGINT):
    """`sarl <command> port=PORT out=OUT ...` (cwd = the repo root), up once ``GET /healthz`` answers ``healthy``."""
    return _sarl_server(command, port, out, healthy, *overrides, stop=stop, cwd=ROOT)
