"""Named places where a chaos test can kill (or signal) a run, deterministically.

``SARL_KILL_AT="<name>:<n>"`` makes the process SIGKILL itself the ``n``-th time it passes
``failpoint("<name>")`` (1-based). The kill is a real ``SIGKILL``: no handler, no cleanup, no
flush, exactly what an out-of-memory kill or a pulled plug does to a run. Without the variable a
failpoint is one dictionary look-up. ``SARL_KILL_AT="<name>:<n>:INT"`` (or ``TERM``) sends that
signal instead, once, at the ``n``-th pass: a Ctrl-C at an exact place (``utils/lifecycle.py``). Names in use: ``episode`` (every decision of a training
episode), ``grad_step``, ``checkpoint_write`` (inside the checkpoint's write: the temporary written, not yet renamed),
``evaluation`` (every decision of an evaluation episode); ``scripts/chaos_resume.py`` uses them.
"""

from __future__ import annotations

import os
import signal

_counts: dict[str, int] = {}
_UNSET = object()
_target_cache = _UNSET


def _target() -> tuple[str, int, signal.Signals] | None:
    """``SARL_KILL_AT`` parsed once per process (failpoints sit in hot loops)."""
    global _target_cache
    if _target_cache is _UNSET:
        spec = os.environ.get("SARL_KILL_AT")
        name, n, sig = ((spec or "").split(":") + ["", ""])[:3]
        _target_cache = (name, int(n or 1), signal.Signals[f"SIG{sig or 'KILL'}"]) if spec else None
    return _target_cache


def failpoint(name: str) -> None:
    target = _target()
    if target is None or target[0] != name:
        return
    _counts[name] = _counts.get(name, 0) + 1
    if target[2] is signal.SIGKILL and _counts[name] >= target[1] or _counts[name] == target[1]:
        os.kill(os.getpid(), target[2])


def hits(name: str) -> int:
    """How often ``name`` was passed in this process (counted only while ``SARL_KILL_AT`` names it)."""
    return _counts.get(name, 0)
