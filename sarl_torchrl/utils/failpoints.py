"""Named places where a chaos test can kill a run with SIGKILL, deterministically.

``SARL_KILL_AT="<name>:<n>"`` makes the process SIGKILL itself the ``n``-th time it passes
``failpoint("<name>")`` (1-based). The kill is a real ``SIGKILL``: no handler, no cleanup, no
flush, exactly what an out-of-memory kill or a pulled plug does to a run. Without the variable a
failpoint is one dictionary look-up. Names in use: ``episode`` (every decision of a training
episode), ``grad_step``, ``checkpoint_write`` (inside the checkpoint's write: the temporary written, not yet renamed),
``evaluation`` (every decision of an evaluation episode); ``scripts/chaos_resume.py`` uses them.
"""

from __future__ import annotations

import os
import signal

_counts: dict[str, int] = {}
_UNSET = object()
_target_cache = _UNSET


def _target() -> tuple[str, int] | None:
    """``SARL_KILL_AT`` parsed once per process (failpoints sit in hot loops)."""
    global _target_cache
    if _target_cache is _UNSET:
        spec = os.environ.get("SARL_KILL_AT")
        name, _, n = (spec or "").partition(":")
        _target_cache = (name, int(n or 1)) if spec else None
    return _target_cache


def failpoint(name: str) -> None:
    target = _target()
    if target is None or target[0] != name:
        return
    _counts[name] = _counts.get(name, 0) + 1
    if _counts[name] >= target[1]:
        os.kill(os.getpid(), signal.SIGKILL)


def hits(name: str) -> int:
    """How often ``name`` was passed in this process (counted only while ``SARL_KILL_AT`` names it)."""
    return _counts.get(name, 0)
