"""Where `sarl compare` runs each ``sarl train``: a local process pool, a Ray cluster, or Slurm (submitit).

Every launcher runs the same command for a run directory on a filesystem every node shares, and the
run's own rules do the rest: a finished run (``summary.json``) is kept, one whose training process
lives (it holds ``run.lock``) is left to it, an interrupted one resumes from its checkpoint
(``resume=true``). So a run lost with its node is simply started again (Ray's task retries,
a resubmitted Slurm job), wherever the engine puts it, and continues from its last checkpoint.

``run.lock`` is an ``flock``. On a local disk the kernel drops it the moment its process dies. On NFS,
Linux turns ``flock`` into a POSIX byte-range lock held through the server (NFSv4 leases, NFSv3's
lockd): it excludes processes on *other* nodes too, but a lock of a node that died is only freed when
the server's lease runs out (NFSv4: ~90 s by default), so a run restarted elsewhere waits
(``launcher.lock_wait_s``) before it gives up with "held". What it does not guarantee: a
filesystem mounted with ``nolock`` or ``local_lock=flock`` (each node then sees only its own locks,
and two nodes could write one run), or Lustre/BeeGFS without their ``flock`` mount option; there,
keep each run to one engine and one compare.

A process started on a node dies with the worker that started it (``setpriv --pdeathsig``, where
util-linux has it), so a lost worker leaves no training process writing behind the engine's back.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import threading
import time
from pathlib import Path

NOT_STARTED = "not started"
STOPPED = "stopped"
HELD = "held"  # a live process elsewhere writes the run (or its node died and its lock lease has not run out)


def _die_with_parent(cmd: list[str]) -> list[str]:
    """``cmd`` so that it gets SIGTERM (and checkpoints) when the process that started it dies."""
    setpriv = shutil.which("setpriv")
    return [setpriv, "--pdeathsig", "TERM", "--", *cmd] if setpriv else list(cmd)


def run_on_node(
    cmd: list[str], d: str, lock_wait_s: float = 0.0, deadline: float | None = None, where: str = ""
) -> int | str | None:
    """One run, on whatever machine calls it: None = already finished, :data:`HELD` = a live process
    writes it, :data:`NOT_STARTED` = past ``deadline`` (``time.time()``); else the training's exit code.
    A stop (SIGINT / SIGTERM / Ray's cancel) reaches the training as one SIGINT: it checkpoints and exits."""
    from ..utils.run_dir import RunLock

    d = Path(d)
    if (d / "summary.json").exists():
        return None
    waited = 0.0
    while RunLock.held(d):
        if waited >= lock_wait_s:
            return HELD
        time.sleep(1.0)
        waited += 1.0
    if (d / "summary.json").exists():
        return None
    if deadline is not None and time.time() > deadline:
        return NOT_STARTED
    d.mkdir(parents=True, exist_ok=True)
    with (d / "run.log").open("a") as log:
        lead = "\n" if log.tell() else ""  # a killed run's last progress line has no newline
        log.write(f"{lead}# sarl compare: started on {socket.gethostname()}, pid {os.getpid()} (parent {os.getppid()}){where}\n")
        log.flush()
        proc = subprocess.Popen(_die_with_parent(cmd), stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        stop = lambda *_: proc.poll() is None and proc.send_signal(signal.SIGINT)  # noqa: E731
        old = signal.signal(signal.SIGTERM, stop) if threading.current_thread() is threading.main_thread() else None
        try:
            while True:
                try:
                    return proc.wait()
                except KeyboardInterrupt:  # Ray's cancel, a Slurm job's SIGINT: let the run checkpoint
                    stop()
        finally:
            if old is not None:
                signal.signal(signal.SIGTERM, old)


class LocalLauncher:
    """``jobs`` training processes at a time on this machine (the default)."""

    name = "local"

    def __init__(self, jobs: int = 1):
        self.jobs = max(1, int(jobs))
        self.procs: set[subprocess.Popen] = set()
        self.stopping = False
        self._lock = threading.Lock()

    def launch(self, cmd: list[str], d: Path, deadline: float | None) -> int | str | None:
        """Run one training process unless a live process writes that run (see :func:`run_on_node`).

        The training process itself holds ``run.lock`` (an flock: it goes when that process dies), so
        a compare killed meanwhile leaves no lock that looks stale while its child still writes."""
        from ..utils.run_dir import RunLock

        if RunLock.held(d) or (d / "summary.json").exists():  # another compare runs or finished it
            return None
        if deadline is not None and time.time() > deadline:
            return NOT_STARTED
        d.mkdir(parents=True, exist_ok=True)
        with (d / "run.log").open("a") as f:
            with self._lock:
                if self.stopping:
                    return STOPPED
                # Its own session: a terminal's Ctrl-C reaches the compare only, which passes on one SIGINT.
                proc = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, start_new_session=True)
                self.procs.add(proc)
            try:
                return proc.wait()
            finally:
                with self._lock:
                    self.procs.discard(proc)

    def stop(self) -> None:
        with self._lock:
            self.stopping = True
            for proc in self.procs:
                proc.send_signal(signal.SIGINT)

    def close(self) -> None:
        pass


class RayLauncher:
    """Each run a Ray task of ``num_cpus`` CPUs on the cluster at ``address`` (None: ``RAY_ADDRESS``,
    else a local cluster Ray starts); a task lost with its node is retried ``max_retries`` times."""

    name = "ray"

    def __init__(self, address: str | None = None, num_cpus: float = 1, max_retries: int = 3, lock_wait_s: float = 120):
        import ray

        self.ray = ray
        ray.init(address=address, ignore_reinit_error=True, log_to_driver=False, include_dashboard=False)
        self.jobs = None  # the cluster's CPUs bound how many run at once
        self.lock_wait_s = float(lock_wait_s)
        self._task = ray.remote(num_cpus=num_cpus, max_retries=int(max_retries))(_ray_run)
        self._refs: set = set()
        self._lock = threading.Lock()
        self.stopping = False

    def launch(self, cmd: list[str], d: Path, deadline: float | None) -> int | str | None:
        with self._lock:
            if self.stopping:
                return STOPPED
            ref = self._task.remote(cmd, str(d), self.lock_wait_s, deadline)
            self._refs.add(ref)
        try:
            return self.ray.get(ref)
        except self.ray.exceptions.TaskCancelledError:
            return STOPPED
        except self.ray.exceptions.RayError as err:  # its retries spent: every node it ran on died
            return f"lost ({type(err).__name__}: {str(err).splitlines()[0][:200]})"
        finally:
            with self._lock:
                self._refs.discard(ref)

    def stop(self) -> None:
        with self._lock:
            self.stopping = True
            for ref in self._refs:
                self.ray.cancel(ref)  # KeyboardInterrupt in the task: its run gets one SIGINT

    def close(self) -> None:
        self.ray.shutdown()


def _ray_run(cmd, d, lock_wait_s, deadline):
    import ray

    return run_on_node(cmd, d, lock_wait_s, deadline, where=f" on ray node {ray.get_runtime_context().get_node_id()}")


class SlurmLauncher:
    """Each run a Slurm job through submitit (``executor=local``: submitit's local executor, for a
    machine without Slurm and for tests); a job that ends without a result (node failure,
    preemption, a kill) is submitted again, up to ``max_retries`` times."""

    name = "slurm"

    def __init__(self, folder: str | Path, executor: str = "slurm", max_retries: int = 3, lock_wait_s: float = 120, **params):
        import submitit

        if executor not in ("slurm", "local"):
            raise ValueError(f"launcher.slurm.executor must be slurm or local, got {executor!r}")
        self.submitit = submitit
        self.executor = submitit.AutoExecutor(folder=str(folder), cluster=None if executor == "slurm" else "local")
        extra = {k: v for k, v in params.items() if v is not None}
        if executor == "slurm" and shutil.which("sbatch") is None:
            raise ValueError("launcher=slurm needs Slurm's sbatch on PATH (or launcher.slurm.executor=local)")
        self.executor.update_parameters(**extra)
        self.jobs, self.max_retries, self.lock_wait_s = None, int(max_retries), float(lock_wait_s)
        self._jobs: set = set()
        self._lock = threading.Lock()
        self.stopping = False

    def launch(self, cmd: list[str], d: Path, deadline: float | None) -> int | str | None:
        for attempt in range(self.max_retries + 1):
            with self._lock:
                if self.stopping:
                    return STOPPED
                job = self.executor.submit(run_on_node, cmd, str(d), self.lock_wait_s, deadline, f" in slurm job {attempt}")
                self._jobs.add(job)
            try:
                return job.result()
            except self.submitit.core.utils.UncompletedJobError as err:  # killed / node lost / preempted: again
                if self.stopping:
                    return STOPPED
                with (d / "run.log").open("a") as log:  # where the run's own story is read
                    log.write(
                        f"\n# sarl compare: slurm job {job.job_id} ended without a result ({str(err).splitlines()[0][:200]}); again\n"
                    )
            finally:
                with self._lock:
                    self._jobs.discard(job)
        return f"lost: {self.max_retries + 1} jobs ended without a result (see {self.executor.folder})"

    def stop(self) -> None:
        with self._lock:
            self.stopping = True
            for job in self._jobs:
                job.cancel(check=False)

    def close(self) -> None:
        pass


def make_launcher(cfg, out: Path):
    """``launcher.name``: local (``jobs`` processes here), ray or slurm."""
    spec = cfg.get("launcher") or {"name": "local"}
    name = spec.get("name", "local")
    if name == "local":
        return LocalLauncher(int(cfg.jobs))
    if name == "ray":
        return RayLauncher(
            spec.get("address"),
            float(spec.get("num_cpus", 1)),
            int(spec.get("max_retries", 3)),
            float(spec.get("lock_wait_s", 120)),
        )
    if name == "slurm":
        s = dict(spec.get("slurm") or {})
        folder = s.pop("folder", None) or Path(out) / ".submitit"
        return SlurmLauncher(
            folder, s.pop("executor", "slurm"), int(spec.get("max_retries", 3)), float(spec.get("lock_wait_s", 120)), **s
        )
    raise ValueError(f"launcher.name must be local, ray or slurm, got {name!r}")
