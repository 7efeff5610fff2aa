"""A run directory that cannot be corrupted: manifest, lock, atomic files, safe checkpoints.

A robot run is days of operator time and a grid hours of machine time, so what a run leaves on
disk must never be silently mixed, overwritten, half-written or able to execute code:

- **Manifest** (``run.json``, written when a run starts): the resolved config and the sha256 of
  every artefact the run depends on (:func:`artefact_digests`: the VLA checkpoint, the task's code).
  ``resume=true`` continues a run only if both match, and says which keys differ, one line each.
- **Never overwritten**: a directory that holds a run is refused unless ``resume=true``.
- **Lock** (``run.lock``): an ``flock`` held by the process that writes the run. The kernel drops
  it when that process dies, however it dies, so a stale lock cannot exist and there is no
  takeover race; the file names the holder's pid and host for people.
- **Atomic files**: every file is written to a temporary beside it, fsynced and renamed, so a
  reader sees the old file or the new one, never half of one.
- **Safe loads**: checkpoints hold tensors and plain Python values only and are read with
  ``torch.load(weights_only=True)``; a planted pickle is refused, not run.
"""

from __future__ import annotations

import copy
import datetime as _dt
import fcntl
import functools
import hashlib
import inspect
import io
import json
import os
import socket
import uuid
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import torch

from .. import CPU_ISA, CPU_ISA_FROM_USER
from .failpoints import failpoint

MANIFEST = "run.json"
LOCK = "run.lock"
#: Keys that change neither what a run computes nor what it reports: they may differ on resume.
RESUME_FREE_KEYS = ("resume", "out", "video", "logger")
# Config keys added after runs on disk were made, with the value that does what those runs did:
# a manifest without the key reads as made with that value.
ADDED_KEYS = {"outer_policy.time_aware": False}
CHECKPOINT_FORMAT = 2


class RunDirError(RuntimeError):
    """A run directory cannot be used as asked; the message says what to do instead."""


# --------------------------------------------------------------------------- atomic files
def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write_bytes(path: Path, data: bytes, before_rename=None) -> Path:
    """Write ``data`` to ``path`` so that a crash leaves the old file or the new one, whole.

    ``before_rename``: called when the temporary is written and synced (a chaos test's kill point).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    if before_rename is not None:
        before_rename()
    os.replace(tmp, path)
    _fsync_dir(path.parent)
    return path


def atomic_write_text(path: Path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode())


def atomic_write_json(path: Path, obj: Any) -> Path:
    return atomic_write_text(path, json.dumps(obj, indent=2) + "\n")


def read_json(path: Path) -> dict:
    """A JSON file of a run; a damaged one is a clear error, not a traceback from deep inside."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError) as err:
        raise RunDirError(f"{path} is unreadable ({err}); move the run away or restore the file") from None


# --------------------------------------------------------------------------- checkpoints
def save_state(path: Path, state: dict) -> Path:
    """``state`` (tensors and plain values only, checked by loading it back) written atomically."""
    buf = io.BytesIO()
    torch.save({"format": CHECKPOINT_FORMAT, **state}, buf)
    data = buf.getvalue()
    try:
        torch.load(io.BytesIO(data), weights_only=True)
    except Exception as err:  # a bug of ours: something that would need pickle to load
        raise TypeError(f"checkpoint state holds a value a safe load refuses: {err}") from None
    return atomic_write_bytes(path, data, before_rename=lambda: failpoint("checkpoint_write"))


def load_state(path: Path) -> dict:
    """A checkpoint written by :func:`save_state`, loaded without running any code from it."""
    path = Path(path)
    try:
        state = torch.load(path, weights_only=True, map_location="cpu")
    except Exception as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise RunDirError(
            f"checkpoint {path} cannot be loaded safely (cut short, corrupt, or not written by sarl-torchrl: "
            f"{first}); move it away to restart the run from scratch"
        ) from None
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        got = state.get("format") if isinstance(state, dict) else type(state).__name__
        raise RunDirError(
            f"checkpoint {path} has format {got!r}, this version reads {CHECKPOINT_FORMAT}; move it away to restart the run"
        )
    return state


# --------------------------------------------------------------------------- the manifest
def flatten(d: Any, prefix: str = "") -> dict[str, Any]:
    if not isinstance(d, dict):
        return {prefix: d}
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        out.update(flatten(v, key) if isinstance(v, dict) and v else {key: v})
    return out


def _free(key: str) -> bool:
    return any(key == f or key.startswith(f + ".") for f in RESUME_FREE_KEYS)


def _comparable(manifest: dict) -> dict[str, Any]:
    """A manifest's config (keys added since filled in, resume-free keys left out) and digests, flat."""
    config = {**ADDED_KEYS, **flatten(manifest.get("config", {}))}
    return {
        **{f"config.{k}": v for k, v in config.items() if not _free(k)},
        **{f"digest.{k}": v for k, v in (manifest.get("digests") or {}).items()},
    }


def _differing(saved: dict, now: dict) -> list[tuple[str, Any, Any]]:
    """(key, saved value, now value) per key whose value differs (resume-free keys ignored), sorted."""
    a, b = _comparable(saved), _comparable(now)
    same = {"digest.task_code": _same_task_code(saved, now)}
    return [
        (k.split(".", 1)[1], a.get(k, "<absent>"), b.get(k, "<absent>"))
        for k in sorted(set(a) | set(b))
        if a.get(k, "<absent>") != b.get(k, "<absent>") and not same.get(k)
    ]


def differing_keys(saved: dict, now: dict) -> list[str]:
    """The config/digest keys two manifests differ in (the keys :func:`manifest_diff` reports)."""
    return [k for k, _, _ in _differing(saved, now)]


def manifest_diff(saved: dict, now: dict) -> list[str]:
    """One line per key whose value differs between two manifests (resume-free keys ignored)."""
    return [f"  {k}: run has {json.dumps(x)}, now {json.dumps(y)}" for k, x, y in _differing(saved, now)]


def _same_task_code(saved: dict, now: dict) -> bool:
    """Both runs' task sources are one listed version (:mod:`sarl_torchrl.envs.task_code`)."""
    from ..envs.task_code import canonical_task_code

    task = (saved.get("config") or {}).get("task")
    if task != (now.get("config") or {}).get("task"):
        return False
    code = [canonical_task_code(task, (m.get("digests") or {}).get("task_code")) for m in (saved, now)]
    return code[0] is not None and code[0] == code[1]


def _sha256_file(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def task_digest(task: str) -> str | None:
    """sha256 over the source of the task's env class and of its project base classes.

    The classes from the package that defines the task (ours or a user's), not ManiSkill's own
    (its version is recorded instead): an edit to a task's scene, reward or success changes it.
    """
    from mani_skill.utils.registration import REGISTERED_ENVS

    from ..envs.maniskill import _import_tasks

    _import_tasks()
    spec = REGISTERED_ENVS.get(task)
    if spec is None:
        return None
    cls = spec.cls
    top = cls.__module__.split(".")[0]
    files = sorted(
        {inspect.getsourcefile(c) for c in cls.__mro__ if c.__module__.split(".")[0] == top and inspect.getsourcefile(c)}
    )
    h = hashlib.sha256()
    for f in files:
        h.update(Path(f).read_bytes())
    return h.hexdigest()


def artefact_digests(cfg) -> dict[str, str | None]:
    """What a result depends on beyond its config: the VLA's weights, the task's code, versions."""
    import mani_skill

    vla = cfg.get("vla") or {}
    out: dict[str, str | None] = {
        "task_code": task_digest(str(cfg.task)) if isinstance(cfg.get("task"), str) else None,
        "mani_skill": getattr(mani_skill, "__version__", None),
    }
    if vla.get("name") == "flow":
        from ..vla.flow import resolve_checkpoint

        out["vla_checkpoint"] = _sha256_file(resolve_checkpoint(vla.get("checkpoint")))
    return out


#: Distributions whose versions a run records (``environment``): what its numbers may depend on
#: beyond its config and digests.
RECORDED_PACKAGES = (
    "torch",
    "torchrl",
    "tensordict",
    "numpy",
    "scipy",
    "mani_skill",
    "sapien",
    "gymnasium",
    "opencv-python-headless",
    "sentence-transformers",
    "transformers",
)


def run_environment() -> dict:
    """Python, platform, CPU, torch's kernel widths and the versions of :data:`RECORDED_PACKAGES`:
    recorded in every manifest, never compared on resume (a run may move machines); where to look
    first when a re-run departs from a shipped run. Fixed for a process: read once
    (``sarl compare`` plans a manifest per run)."""
    return copy.deepcopy(_process_environment())


@functools.cache
def _process_environment() -> dict:
    import platform
    from importlib.metadata import PackageNotFoundError, version

    def ver(name: str) -> str | None:
        try:
            return version(name)
        except PackageNotFoundError:
            return None

    cpu = None
    try:
        cpu = next(
            (ln.split(":", 1)[1].strip() for ln in Path("/proc/cpuinfo").read_text().splitlines() if ln.startswith("model name")),
            None,
        )
    except OSError:
        pass
    return {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpu": cpu,
        # Kernel widths change results in the last bit (sarl_torchrl.CPU_ISA).
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "cpu_isa_env": {name: os.environ.get(name) for name in CPU_ISA},
        "cpu_isa_from_user": dict(CPU_ISA_FROM_USER),
        "packages": {name: ver(name) for name in RECORDED_PACKAGES},
    }


def make_manifest(cfg, command: str) -> dict:
    from omegaconf import OmegaConf

    return {
        "command": command,
        "config": OmegaConf.to_container(cfg, resolve=True),
        "digests": artefact_digests(cfg),
        "environment": run_environment(),
    }


def holds_run(out: Path) -> list[str]:
    """What in ``out`` shows a run is there (empty: the directory is free)."""
    out = Path(out)
    return [n for n in (MANIFEST, "summary.json", "checkpoint") if (out / n).exists()]


def open_run(out: Path, cfg, command: str, resume: bool) -> dict:
    """Claim ``out`` for a run: refuse to overwrite, check a resume, write the manifest.

    Returns the manifest in force (the saved one on resume, with its ``wandb_id``).
    """
    out = Path(out)
    now = make_manifest(cfg, command)
    there = holds_run(out)
    if there and not resume:
        raise RunDirError(
            f"out={out} already holds a run ({', '.join(there)}): continue it with resume=true, "
            f"or write this one elsewhere with out=<another directory>"
        )
    if (out / MANIFEST).exists() and resume:
        saved = read_json(out / MANIFEST)
        diff = manifest_diff(saved, now)
        if diff:
            raise RunDirError(
                f"resume=true refused: out={out} was made with other settings ({len(diff)} differ):\n"
                + "\n".join(diff)
                + "\nrun with the run's values, or write elsewhere with out=<another directory>"
            )
        return saved
    if there and resume:
        raise RunDirError(
            f"out={out} holds {', '.join(there)} but no {MANIFEST} (made by an older version): "
            "its settings cannot be checked, so it is not resumed; write elsewhere with out=<another directory>"
        )
    now.update(created_utc=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"), wandb_id=uuid.uuid4().hex[:12])
    atomic_write_json(out / MANIFEST, now)
    return now


@contextmanager
def claimed_run(out: Path, cfg, command: str, resume: bool = False):
    """Hold ``out``'s lock and its checked manifest (:func:`open_run`) for the body of a command.

    A run that fails before it leaves anything but its new manifest removes it again, so the
    directory stays free for a corrected retry.
    """
    out = Path(out)
    with RunLock(out):
        fresh = not holds_run(out)
        manifest = open_run(out, cfg, command, resume=resume)
        try:
            yield manifest
        except BaseException:
            if fresh and holds_run(out) == [MANIFEST]:
                (out / MANIFEST).unlink()
            raise


# --------------------------------------------------------------------------- the lock
class RunLock:
    """``flock`` on ``out/run.lock`` for as long as the writing process lives (see module docstring)."""

    def __init__(self, out: Path):
        self.path = Path(out) / LOCK
        self._fd: int | None = None

    def acquire(self) -> "RunLock":
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 200).decode(errors="replace").strip() or "another process"
            os.close(fd)
            raise RunDirError(f"{self.path.parent} is being written by {holder}; wait for it or stop it first") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"pid {os.getpid()} on {socket.gethostname()}\n".encode())
        os.fsync(fd)
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    @staticmethod
    def held(out: Path) -> bool:
        """Whether a live process holds ``out``'s lock (without taking it)."""
        path = Path(out) / LOCK
        if not path.exists():
            return False
        fd = os.open(path, os.O_RDONLY)
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        finally:
            os.close(fd)  # closing drops a shared lock we may have taken
        return False

    def __enter__(self) -> "RunLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
