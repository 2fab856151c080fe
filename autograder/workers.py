"""Grading worker processes: one student at a time each, killed and replaced on overrun.

Why processes: nbgrader's converters chdir into the course root and keep module state, so
they cannot share a process between concurrent students; a process also bounds a student's
total grading time (its kernel included) and keeps one crash from touching the others. A
worker is reused for successive students because importing nbgrader alone takes seconds.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import resource
import threading
import time
from multiprocessing.connection import Connection
from pathlib import Path

import psutil

from autograder.config import KERNEL_ENV, ensure_nbgrader_tools_on_path
from autograder.runner import StudentJob, StudentOutcome, load_runner

READY = "ready"
STARTUP_TIMEOUT = 300.0
"""Seconds a new worker may take to import nbgrader and the runner."""
WORKER_MEMORY_BYTES = 4 << 30
"""Address space of a grading worker (it runs no student code; what it reads from a sandbox
is capped, so this only stops a bug of ours from taking the host's memory)."""


def worker_main(conn: Connection, runner_spec: str, log_path: str) -> None:
    """Entry point of a worker process: grade the jobs received on ``conn`` until ``None``."""
    # The kernel inherits these file descriptors and this environment. Its own noise
    # (e.g. "Kernel is running over TCP without encryption") goes to the worker log, not
    # to the instructor's terminal or the student's feedback.
    fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    os.environ.update(KERNEL_ENV)
    resource.setrlimit(resource.RLIMIT_AS, (WORKER_MEMORY_BYTES, WORKER_MEMORY_BYTES))
    ensure_nbgrader_tools_on_path()
    from autograder.sandbox import become_subreaper

    become_subreaper()  # orphans of student code come back to us, to be killed
    runner = load_runner(runner_spec)
    import nbgrader.apps  # noqa: F401  (the slow import, done before the clock starts)

    conn.send(READY)
    while True:
        try:
            job = conn.recv()
        except EOFError:
            return
        if job is None:
            return
        try:
            outcome = runner.grade(job)
        except Exception as exc:  # the runner itself broke: report it, keep serving
            outcome = StudentOutcome("error", f"grader error: {type(exc).__name__}: {exc}")
        conn.send(outcome)


class GradingWorker:
    """A worker process that grades one job at a time, restarted after a kill or crash."""

    def __init__(self, runner_spec: str, log_path: Path) -> None:
        self.runner_spec = runner_spec
        self.log_path = log_path
        self._process: multiprocessing.process.BaseProcess | None = None
        self._conn: Connection | None = None
        self._ready = False
        self._lock = threading.Lock()  # kill() may come from another thread on Ctrl-C

    def start(self) -> None:
        # spawn, not fork: the parent may hold threads (tqdm, the job pool) and SQLite handles.
        ctx = multiprocessing.get_context("spawn")
        parent_end, child_end = ctx.Pipe()
        process = ctx.Process(
            target=worker_main,
            args=(child_end, self.runner_spec, str(self.log_path)),
            name="rlcourse-grader",
            daemon=True,
        )
        process.start()
        child_end.close()
        self._process, self._conn, self._ready = process, parent_end, False

    def _ensure_ready(self) -> None:
        if self._process is None or not self._process.is_alive():
            self.kill()
            self.start()
        if self._ready:
            return
        if self._conn is None or not self._conn.poll(STARTUP_TIMEOUT) or self._recv() != READY:
            self.kill()
            raise RuntimeError(f"grading worker failed to start; see {self.log_path}")
        self._ready = True

    def _recv(self) -> object:
        try:
            return self._conn.recv() if self._conn is not None else None
        except (EOFError, OSError):
            return None

    def run(self, job: StudentJob, timeout: float) -> StudentOutcome:
        """Grade ``job``; a worker that overruns ``timeout`` seconds is killed with its kernel."""
        try:
            self._ensure_ready()
            process, conn = self._process, self._conn
            if process is None or conn is None:
                raise RuntimeError("worker was stopped")
            started = time.monotonic()
            conn.send(job)
            if not conn.poll(timeout):
                self.kill()
                return StudentOutcome(
                    "timeout", f"grading took longer than {timeout:g} s and was stopped"
                )
            outcome = self._recv()
        except (RuntimeError, OSError) as exc:  # killed meanwhile (Ctrl-C), or failed to start
            self.kill()
            return StudentOutcome("error", f"grading worker failed: {exc}")
        if isinstance(outcome, StudentOutcome):
            outcome.seconds = round(time.monotonic() - started, 2)
            return outcome
        process.join(5)
        code = process.exitcode
        self.kill()
        return StudentOutcome("error", f"the grading process died (exit code {code})")

    def kill(self) -> None:
        """Kill the worker and everything it started (the kernel runs in its own session)."""
        with self._lock:
            process, conn = self._process, self._conn
            self._process, self._conn, self._ready = None, None, False
        if process is not None and process.pid is not None:
            _kill_tree(process.pid)
            process.join(5)
        if conn is not None:
            conn.close()

    def close(self) -> None:
        """Stop the worker politely, or kill it."""
        if self._process is not None and self._process.is_alive() and self._conn is not None:
            with contextlib.suppress(OSError):
                self._conn.send(None)
            self._process.join(10)
        self.kill()


def _kill_tree(pid: int) -> None:
    try:
        root = psutil.Process(pid)
        procs = root.children(recursive=True) + [root]
    except psutil.NoSuchProcess:
        return
    for proc in procs:
        with contextlib.suppress(psutil.NoSuchProcess):
            proc.kill()
    psutil.wait_procs(procs, timeout=5)


# --------------------------------------------------------------------------- Ray


class RayGradingWorker:
    """A :class:`GradingWorker` hosted by a Ray actor, for ``rlcourse grade --backend ray``.

    Same semantics as a local worker (one student at a time, a process per worker, killed
    on overrun); the actor runs on whichever node Ray places it. Jobs carry file paths, so
    on a multi-node cluster the course folder and OUT must be visible at the same paths on
    every node (a shared filesystem, as nbgrader's exchange already assumes). A local Ray
    instance (no cluster) needs nothing more.
    """

    _actor_class = None

    def __init__(self, runner_spec: str, log_path: Path) -> None:
        import ray

        if RayGradingWorker._actor_class is None:
            RayGradingWorker._actor_class = ray.remote(num_cpus=1, max_restarts=0)(_RayWorkerActor)
        self._ray = ray
        self._args = (runner_spec, str(log_path))
        self._actor = None

    def start(self) -> None:
        self._actor = self._actor_class.remote(*self._args)

    def run(self, job: StudentJob, timeout: float) -> StudentOutcome:
        if self._actor is None:
            self.start()
        try:
            # the actor enforces `timeout` itself; the margin covers its start and transfer
            return self._ray.get(self._actor.run.remote(job, timeout), timeout=timeout + STARTUP_TIMEOUT)
        except self._ray.exceptions.GetTimeoutError:
            self.kill()
            return StudentOutcome("timeout", f"grading took longer than {timeout:g} s and was stopped")
        except self._ray.exceptions.RayError as exc:
            self.kill()
            return StudentOutcome("error", f"the Ray grading worker failed: {type(exc).__name__}")

    def kill(self) -> None:
        actor, self._actor = self._actor, None
        if actor is not None:
            with contextlib.suppress(Exception):
                self._ray.get(actor.close.remote(), timeout=15)  # kills its grading process tree
            with contextlib.suppress(Exception):
                self._ray.kill(actor)

    def close(self) -> None:
        self.kill()


class _RayWorkerActor:
    """The Ray actor: a local :class:`GradingWorker` on the actor's node."""

    def __init__(self, runner_spec: str, log_path: str) -> None:
        Path(log_path).parent.mkdir(parents=True, exist_ok=True)
        self.worker = GradingWorker(runner_spec, Path(log_path))
        self.worker.start()

    def run(self, job: StudentJob, timeout: float) -> StudentOutcome:
        return self.worker.run(job, timeout)

    def close(self) -> None:
        self.worker.close()


def ensure_ray() -> None:
    """Connect to Ray: the cluster named by ``RAY_ADDRESS`` (e.g. ``auto``), else a local one."""
    try:
        import ray
    except ImportError:
        raise RuntimeError(
            "--backend ray needs Ray, which is not installed: pip install -e '.[ray]' "
            "(or use --backend local)"
        ) from None
    if not ray.is_initialized():
        ray.init(ignore_reinit_error=True, include_dashboard=False, log_to_driver=False)
