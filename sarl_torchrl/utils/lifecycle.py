"""What a command opens, closed in one place; Ctrl-C as a request to stop, not a crash.

**Closing.** The parts that hold a connection or a process — a VLA client (``OpenPIVLA``'s
websocket), a VLM client (``ChatVLM``'s HTTP pool), env worker processes — are registered with
:func:`track` where they are made (:mod:`sarl_torchrl.factories`, :func:`~sarl_torchrl.episodes.make_workers`),
and :func:`close_all` closes them, newest first. The CLI calls it in a ``finally`` around every
command (normal exit, error, Ctrl-C); an env worker process calls it as it exits. Nothing
network-facing is closed from ``__del__``: a close that does a network handshake, run by the
garbage collector, can block forever (websockets' sync ``close`` joins its receiver thread), and
that hung ``sarl eval vla=openpi`` after it had written its summary.

**Stopping.** :class:`StopRequest` turns the first SIGINT (Ctrl-C) or SIGTERM (a scheduler's
pre-emption) into a flag the training loop reads at episode boundaries: the run writes a
checkpoint of where it is and exits (:class:`RunInterrupted`, exit 130); a second signal stops at
once (``KeyboardInterrupt``; the last checkpoint stays). Env worker processes ignore both
(:func:`ignore_stop_signals`): the process that owns them stops them, so a Ctrl-C that reaches the
whole process group does not break a worker mid-step.
"""

from __future__ import annotations

import signal
import sys
import threading
import weakref
from contextlib import contextmanager
from typing import Callable

_open: list[tuple[weakref.ref, Callable | None, str]] = []
_lock = threading.Lock()


def track(obj, close: Callable | None = None):
    """Register ``obj`` to be closed by :func:`close_all` (``close(obj)``, default ``obj.close()``); returns ``obj``.

    Held by a weak reference: tracking keeps nothing alive, and a part already collected is skipped.
    """
    with _lock:
        _open.append((weakref.ref(obj), close, type(obj).__name__))
    return obj


def close_all() -> None:
    """Close every tracked part, newest first; a failing close is reported on stderr, never
    raised, so one broken part cannot keep the others open."""
    with _lock:
        items, _open[:] = list(_open), []
    errors = []
    for ref, close, name in reversed(items):
        obj = ref()
        if obj is None:
            continue
        try:
            close(obj) if close is not None else obj.close()
        except Exception as err:  # noqa: BLE001 - report and go on closing the rest
            errors.append(f"{name}: {type(err).__name__}: {err}")
    for e in errors:
        print(f"sarl: closing {e}", file=sys.stderr)


@contextmanager
def owned():
    """Everything tracked inside the block is closed when it ends, however it ends."""
    try:
        yield
    finally:
        close_all()


def close_at_worker_exit() -> None:
    """In an env worker process: close what it tracked as the process exits. Worker processes
    end through ``multiprocessing``'s exit path, which runs its finalizers but not ``atexit``."""
    from multiprocessing import util

    util.Finalize(None, close_all, exitpriority=100)


def ignore_stop_signals() -> None:
    """In an env worker process: leave SIGINT and SIGTERM to the process that owns the worker."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)


@contextmanager
def stop_signals_end_the_block():
    """For a server whose loop handles SIGINT/SIGTERM itself (uvicorn): a signal it passes on
    after its graceful shutdown (uvicorn re-raises it) is absorbed here, so the command goes on to
    write its summary and exits 0 (a requested stop is a normal end)."""
    main = threading.current_thread() is threading.main_thread()
    previous = {s: signal.signal(s, lambda _sig, _f: None) for s in StopRequest.SIGNALS} if main else {}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


class RunInterrupted(Exception):
    """A run stopped on request after writing a checkpoint; ``resume=true`` continues it."""

    def __init__(self, message: str):
        super().__init__(message)


class StopRequest:
    """The first SIGINT/SIGTERM sets :attr:`requested`; a second raises ``KeyboardInterrupt``.

    Use as a context manager around the work that can stop cleanly; the previous handlers come
    back when it ends. Outside the main thread (signals cannot be caught there) it never fires.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.requested = False
        self.signal_name: str | None = None
        self._previous: dict = {}
        self._listeners: list[Callable[[], None]] = []

    def on_request(self, listener: Callable[[], None]) -> None:
        """Call ``listener()`` at the first signal (e.g. to pass it on to child processes)."""
        self._listeners.append(listener)

    def _handle(self, signum, _frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        self.signal_name = signal.Signals(signum).name
        print(
            f"\nsarl: {self.signal_name} received: stopping at the next safe point (send it again to stop at once)",
            file=sys.stderr,
            flush=True,
        )
        for listener in self._listeners:
            listener()

    def __enter__(self) -> "StopRequest":
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()
