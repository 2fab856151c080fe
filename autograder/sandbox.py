"""Run the harness (autograder/harness.py) on one submission inside an OS-level sandbox.

Mechanisms, all from the OS (no Docker):

- a scratch copy of the submission folder per run; the harness copies it into the only
  writable place (a size-limited tmpfs under bubblewrap, a private temp folder otherwise);
- its own session / process group, killed as a whole (and, under bubblewrap, its own PID
  namespace: when the sandbox's init dies the kernel kills every process left in it, so
  background processes cannot outlive grading);
- rlimits: CPU seconds, address space, number of processes (per sandbox: each concurrent
  sandbox gets its own uid when we are root), file size, no core dumps; a wall-clock
  watchdog per step (cell or question) and per submission; output captured to a log whose
  size the file-size limit bounds;
- network: a new network namespace (no interfaces but a down loopback), plus an audit
  hook in the harness;
- an unprivileged uid when started as root (the harness drops to it with no_new_privs
  before reading anything of the student's);
- with ``bwrap`` (bubblewrap) on PATH: a mount namespace holding read-only binds of the
  system, the Python installation, the venv and the rlcourse package, plus the harness
  file, a tmpfs home and /tmp. The course (solutions/, lessons/), OUT with the gradebook,
  the grading specs in autograder/ and the other submissions are simply not there.

Without bwrap (macOS, minimal containers) the same rlimits, process group, uid drop (when
the interpreter is reachable by an unprivileged user) and network namespace (when allowed)
apply, with a warning that course files stay readable to student code.

The grader drives the harness step by step and restarts it after a crash or a timeout,
skipping the step that failed, so a segfault in one question costs only that question.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import json
import os
import resource
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import psutil

HARNESS = Path(__file__).with_name("harness.py")
SANDBOX_ROOT = "/sandbox"
UID_BASE = 61000
UID_SLOTS = 256
LOCK_DIR = Path(tempfile.gettempdir()) / "rlcourse-sandbox-uids"
SYSTEM_DIRS = ("/usr", "/bin", "/sbin", "/lib", "/lib32", "/lib64", "/etc")
CLONE_NEWUSER, CLONE_NEWNET = 0x10000000, 0x40000000
SANDBOX_MODES = ("auto", "bwrap", "none")


class SandboxWarning(UserWarning):
    """The sandbox is weaker than intended (no bubblewrap, no uid drop)."""


@dataclass(frozen=True)
class Limits:
    step_seconds: float = 120.0
    """Wall time of one cell or one question's hidden cases."""
    total_seconds: float = 900.0
    """Wall time of the whole submission, restarts included."""
    cpu_seconds: int = 600
    memory_bytes: int = 3 << 30
    processes: int = 96
    file_bytes: int = 16 << 20
    scratch_bytes: int = 128 << 20


@dataclass
class Question:
    """A question as the harness sees it: the function name and the encoded hidden cases."""

    grade_id: str
    function: str
    cases: list[dict[str, Any]]
    helpers: list[str] = field(default_factory=list)


@dataclass
class HarnessResult:
    mode: str
    cells: dict[int, dict[str, Any]] = field(default_factory=dict)
    """Cell index → end event (``error``/``out``), or ``{"error": "crashed ..."}``."""
    cases: dict[str, dict[int, dict[str, Any]]] = field(default_factory=dict)
    tripwire: dict[str, list[str]] = field(default_factory=dict)
    problems: dict[str, str] = field(default_factory=dict)
    """grade_id → ``timeout`` / ``crashed`` for questions whose cases did not all come back."""
    attempts: int = 0
    notes: list[str] = field(default_factory=list)
    ready: bool = False
    """The harness got past the last cell (so a run with no questions is complete)."""


# --------------------------------------------------------------------------- mode


_BWRAP_OK: bool | None = None


def bwrap_works() -> bool:
    """bubblewrap is installed and can create namespaces here (probed once per process)."""
    global _BWRAP_OK
    if _BWRAP_OK is None:
        exe = shutil.which("bwrap")
        _BWRAP_OK = False
        if exe:
            try:
                probe = subprocess.run(
                    [exe, *_unshare_flags(), "--ro-bind", "/", "/", "--proc", "/proc", "true"],
                    capture_output=True,
                    timeout=20,
                )
                _BWRAP_OK = probe.returncode == 0
            except (OSError, subprocess.TimeoutExpired):
                _BWRAP_OK = False
    return _BWRAP_OK


def resolve_mode(requested: str = "auto") -> str:
    """``bwrap`` or ``none``; ``auto`` picks bwrap when it works and warns otherwise."""
    if requested not in SANDBOX_MODES:
        raise ValueError(f"unknown sandbox {requested!r} (auto, bwrap, none)")
    if requested == "none":
        return "none"
    if bwrap_works():
        return "bwrap"
    if requested == "bwrap":
        raise RuntimeError("bwrap (bubblewrap) is not installed or cannot create namespaces")
    warnings.warn(
        "bubblewrap (bwrap) is not available: student code runs with rlimits, its own process "
        "group and (if possible) another uid, but can read files this user can read. Install "
        "it (Debian/Ubuntu: apt-get install bubblewrap) for the full sandbox.",
        SandboxWarning,
        stacklevel=2,
    )
    return "none"


def _unshare_flags() -> list[str]:
    if os.geteuid() == 0:
        # No user namespace as root: the harness then drops to a real unprivileged uid,
        # which the kernel's process-count limit applies to (root-mapped uids are exempt).
        return ["--unshare-ipc", "--unshare-pid", "--unshare-net", "--unshare-uts", "--unshare-cgroup-try"]
    return ["--unshare-all"]


# --------------------------------------------------------------------------- uid slots


@contextlib.contextmanager
def uid_slot() -> Iterator[int | None]:
    """An unprivileged uid of our own for one sandbox, when running as root; else None.

    Each concurrent sandbox gets a distinct uid so that one fork bomb's process count cannot
    starve another student's sandbox, and so that leftovers can be killed by uid.
    """
    if os.geteuid() != 0:
        yield None
        return
    LOCK_DIR.mkdir(mode=0o700, exist_ok=True)
    for slot in range(UID_SLOTS):
        fh = open(LOCK_DIR / f"{slot}.lock", "w")  # noqa: SIM115 (held for the whole run)
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            continue
        try:
            yield UID_BASE + slot
        finally:
            _kill_uid(UID_BASE + slot)
            fh.close()
        return
    raise RuntimeError("no free sandbox uid")


_SUBREAPER = False


def become_subreaper() -> None:
    """Make this process adopt orphaned descendants (Linux ``PR_SET_CHILD_SUBREAPER``), so a
    student's background process that escapes the sandbox's process group without bubblewrap
    is still ours to kill. Only for a process that runs nothing but sandboxes (the grading
    worker): every descendant it has after a session is then the session's. Elsewhere a no-op."""
    global _SUBREAPER
    if not sys.platform.startswith("linux"):
        return
    with contextlib.suppress(OSError, AttributeError):
        _SUBREAPER = ctypes.CDLL(None, use_errno=True).prctl(36, 1, 0, 0, 0) == 0  # PR_SET_CHILD_SUBREAPER


def _kill_uid(uid: int) -> None:
    procs = [p for p in psutil.process_iter(["uids"]) if p.info["uids"] and p.info["uids"].real == uid]
    for proc in procs:
        with contextlib.suppress(psutil.Error):
            proc.kill()
    psutil.wait_procs(procs, timeout=5)


def _reachable_by_others(path: Path) -> bool:
    """Can an unprivileged user execute ``path`` (every ancestor searchable by others)?"""
    path = path.resolve()
    for part in [*path.parents, path]:
        try:
            mode = part.stat().st_mode
        except OSError:
            return False
        if not mode & 0o001 and part != path:
            return False
    return bool(path.stat().st_mode & 0o005)


# --------------------------------------------------------------------------- command


def _python_binds() -> list[str]:
    import rlcourse

    paths = {Path(sys.base_prefix).resolve(), Path(sys.prefix).resolve()}
    paths.add(Path(os.path.realpath(sys.executable)).parent)
    paths.add(Path(rlcourse.__file__).resolve().parent)
    kept: list[str] = []
    for path in sorted(paths, key=lambda p: len(p.parts)):
        if any(path.is_relative_to(s) for s in SYSTEM_DIRS if Path(s).exists()):
            continue
        if any(path.is_relative_to(k) for k in kept):
            continue
        kept.append(str(path))
    return kept


def _bwrap_command(submission: Path, limits: Limits) -> list[str]:
    cmd = [shutil.which("bwrap") or "bwrap", *_unshare_flags(), "--die-with-parent", "--new-session"]
    for d in SYSTEM_DIRS:
        if Path(d).exists():
            cmd += ["--ro-bind", d, d]
    cmd += ["--proc", "/proc", "--dev", "/dev"]
    cmd += ["--perms", "1777", "--size", str(limits.scratch_bytes), "--tmpfs", "/tmp"]
    made: set[str] = {"/"}
    for path in _python_binds():
        for parent in reversed(Path(path).parents):
            if str(parent) not in made:
                cmd += ["--perms", "0755", "--dir", str(parent)]
                made.add(str(parent))
        cmd += ["--ro-bind", path, path]
    cmd += ["--perms", "0755", "--dir", SANDBOX_ROOT]
    cmd += ["--ro-bind", str(HARNESS), f"{SANDBOX_ROOT}/harness.py"]
    cmd += ["--ro-bind", str(submission), f"{SANDBOX_ROOT}/submission"]
    cmd += ["--perms", "1777", "--size", str(limits.scratch_bytes), "--tmpfs", f"{SANDBOX_ROOT}/work"]
    cmd += ["--perms", "1777", "--tmpfs", "/home/student", "--chdir", f"{SANDBOX_ROOT}/work"]
    return cmd


def _environment(home: str, tmp: str) -> dict[str, str]:
    return {
        "PATH": "/usr/bin:/bin",
        "HOME": home,
        "TMPDIR": tmp,
        "MPLCONFIGDIR": tmp,
        "MPLBACKEND": "Agg",
        "RLCOURSE_FAST": "1",
        "LANG": "C.UTF-8",
        # One thread per BLAS: parallel grading does not oversubscribe, and the
        # process-count limit is not spent on BLAS worker threads.
        "OPENBLAS_NUM_THREADS": "1",
        "OMP_NUM_THREADS": "1",
        "MKL_NUM_THREADS": "1",
    }


def _preexec(limits: Limits, unshare_net: bool) -> Any:
    def apply() -> None:
        # Runs in the child between fork and exec (its own session already).
        if unshare_net:
            libc = ctypes.CDLL(None, use_errno=True)
            flags = CLONE_NEWNET if os.geteuid() == 0 else CLONE_NEWUSER | CLONE_NEWNET
            libc.unshare(flags)  # best effort: refused where namespaces are disabled
        cpu = int(limits.cpu_seconds)
        resource.setrlimit(resource.RLIMIT_CPU, (cpu, cpu + 5))
        resource.setrlimit(resource.RLIMIT_AS, (limits.memory_bytes, limits.memory_bytes))
        resource.setrlimit(resource.RLIMIT_FSIZE, (limits.file_bytes, limits.file_bytes))
        resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
        nproc = limits.processes
        if os.geteuid() != 0:  # the count is per user: leave room for what the user runs now
            nproc += _tasks_of_this_user()
        resource.setrlimit(resource.RLIMIT_NPROC, (nproc, nproc))
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # over-long writes fail instead of killing

    return apply


def _tasks_of_this_user() -> int:
    uid = os.getuid()
    total = 0
    for proc in psutil.process_iter(["uids", "num_threads"]):
        if proc.info["uids"] and proc.info["uids"].real == uid:
            total += proc.info["num_threads"] or 1
    return total


# --------------------------------------------------------------------------- driving


class _Session:
    """One harness process; yields its events with per-step deadlines."""

    def __init__(self, cmd: list[str], env: dict[str, str], cwd: str, log: Any, preexec: Any) -> None:
        self.started = time.time()
        read_fd, write_fd = os.pipe()
        self.proc = subprocess.Popen(
            [*cmd, str(write_fd)],  # the harness's result channel (inherited through bwrap)
            stdin=subprocess.PIPE,
            stdout=log,
            stderr=log,
            cwd=cwd,
            env=env,
            pass_fds=(write_fd,),
            start_new_session=True,
            preexec_fn=preexec,
        )
        os.close(write_fd)
        self.read_fd = read_fd
        self.buffer = b""

    def send(self, message: dict[str, Any]) -> bool:
        try:
            assert self.proc.stdin is not None
            self.proc.stdin.write((json.dumps(message) + "\n").encode())
            self.proc.stdin.flush()
            return True
        except (BrokenPipeError, OSError):
            return False

    def next_event(self, deadline: float) -> dict[str, Any] | str:
        """The next event, or ``"eof"`` / ``"timeout"``."""
        while b"\n" not in self.buffer:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return "timeout"
            ready, _, _ = select.select([self.read_fd], [], [], remaining)
            if not ready:
                return "timeout"
            chunk = os.read(self.read_fd, 1 << 20)
            if not chunk:
                return "eof"
            self.buffer += chunk
            if len(self.buffer) > 256 << 20:
                return "eof"  # a flood on the result channel: treat as a crash
        line, self.buffer = self.buffer.split(b"\n", 1)
        try:
            event = json.loads(line)
        except ValueError:
            return {"ev": "garbage"}
        return event if isinstance(event, dict) else {"ev": "garbage"}

    def close(self) -> None:
        try:  # before the kill: a process that left the group (setsid) is still a descendant
            descendants = psutil.Process(self.proc.pid).children(recursive=True)
        except psutil.Error:
            descendants = []
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.proc.pid, signal.SIGKILL)
        for child in descendants:
            with contextlib.suppress(psutil.Error):
                child.kill()
        with contextlib.suppress(ProcessLookupError):
            self.proc.kill()
        self.proc.wait()
        # Orphans of the session (double forks, or setsid children whose parent died first)
        # were re-parented to us if we are a grading worker (a subreaper that runs nothing
        # else): kill every descendant started since the session began. Under bubblewrap the
        # PID namespace already took them.
        if _SUBREAPER:
            with contextlib.suppress(psutil.Error):
                for child in psutil.Process().children(recursive=True):
                    with contextlib.suppress(psutil.Error):
                        if child.create_time() >= self.started - 1:
                            child.kill()
        if self.proc.stdin is not None:
            with contextlib.suppress(OSError):
                self.proc.stdin.close()
        os.close(self.read_fd)


def run_harness(
    cells: list[dict[str, Any]],
    questions: list[Question],
    submission_dir: Path | None,
    tripwire: list[str],
    log_path: Path,
    limits: Limits,
    mode: str = "auto",
) -> HarnessResult:
    """Execute ``cells`` then call each question's function on its cases, in the sandbox."""
    mode = resolve_mode(mode)
    result = HarnessResult(mode)
    started = time.monotonic()
    skip: set[int] = set()
    pending = [q.grade_id for q in questions]
    by_id = {q.grade_id: q for q in questions}
    with contextlib.ExitStack() as stack:
        scratch = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="rlcourse-sandbox-")))
        uid = stack.enter_context(uid_slot())
        submission = scratch / "submission"
        if submission_dir is not None:
            shutil.copytree(submission_dir, submission, symlinks=True, ignore=shutil.ignore_patterns(".*"))
        else:
            submission.mkdir()
        if mode == "bwrap":
            cmd = _bwrap_command(submission, limits)
            cmd += [sys.executable, "-I", "-W", "ignore", f"{SANDBOX_ROOT}/harness.py"]
            env = _environment("/home/student", "/tmp")
            workdir, sub_in, cwd = f"{SANDBOX_ROOT}/work", f"{SANDBOX_ROOT}/submission", str(scratch)
        else:
            work = scratch / "work"
            work.mkdir()
            tool = scratch / "harness.py"
            shutil.copyfile(HARNESS, tool)
            if uid is not None and not _reachable_by_others(Path(sys.executable)):
                result.notes.append(
                    f"{sys.executable} is not usable by an unprivileged user: student code ran as root"
                )
                uid = None
            for path in (scratch, work):
                os.chmod(path, 0o711 if path == scratch else 0o777)
            cmd = [sys.executable, "-I", "-W", "ignore", str(tool)]
            env = _environment(str(work), str(work))
            workdir, sub_in, cwd = str(work), str(submission), str(work)
        with open(log_path, "ab") as log:
            while (pending or not result.ready) and time.monotonic() - started < limits.total_seconds:
                result.attempts += 1
                setup = {
                    "cells": [dict(c, skip=i in skip) for i, c in enumerate(cells)],
                    "tripwire": tripwire,
                    "uid": uid,
                    "workdir": workdir,
                    "submission": sub_in,
                }
                session = _Session(cmd, env, cwd, log, _preexec(limits, unshare_net=mode == "none"))
                try:
                    _drive(session, setup, pending, by_id, skip, result, started, limits)
                finally:
                    session.close()
                if result.attempts > len(cells) + len(questions) + 1:
                    break
        for gid in pending:
            result.problems.setdefault(gid, "timeout")
    return result


def _drive(
    session: _Session,
    setup: dict[str, Any],
    pending: list[str],
    by_id: dict[str, Question],
    skip: set[int],
    result: HarnessResult,
    started: float,
    limits: Limits,
) -> None:
    """Run one harness process until it finishes, crashes or overruns a step."""

    def deadline() -> float:
        return min(time.monotonic() + limits.step_seconds, started + limits.total_seconds)

    if not session.send(setup):
        return
    step: tuple[str, Any] = ("start", None)
    until = deadline()
    while True:
        event = session.next_event(until)
        if isinstance(event, str):  # eof (crash, exit) or timeout: blame the current step
            what = "timeout" if event == "timeout" else "crashed"
            kind, where = step
            if kind == "cell":
                skip.add(where)
                why = "ran too long" if what == "timeout" else "ended the process"
                result.cells[where] = {"error": f"{what} (the cell {why})"}
            elif kind == "question":
                result.problems[where] = what
                pending.remove(where)
            else:  # before the first cell, or after the last event: nothing to blame
                for gid in list(pending):
                    result.problems[gid] = what
                pending.clear()
            return
        ev = event.get("ev")
        if ev == "cell" and isinstance(event.get("i"), int):
            i = event["i"]
            if event.get("phase") == "start":
                step, until = ("cell", i), deadline()
            elif i not in result.cells:
                result.cells[i] = {"error": event.get("error"), "out": event.get("out", "")}
        elif ev in ("ready", "qend"):
            result.ready = result.ready or ev == "ready"
            if ev == "qend" and step[0] == "question" and event.get("q") == step[1]:
                gid = step[1]
                result.tripwire[gid] = [str(x) for x in event.get("tripwire", [])][:20]
                pending.remove(gid)
            if not pending:
                session.send({"done": True})
                return
            q = by_id[pending[0]]
            result.cases[q.grade_id] = {}
            step, until = ("question", q.grade_id), deadline()
            if not session.send({"q": q.grade_id, "fn": q.function, "cases": q.cases, "helpers": q.helpers}):
                continue  # the read that follows sees eof
        elif ev == "case" and step[0] == "question" and event.get("q") == step[1]:
            k = event.get("k")
            if isinstance(k, int) and k not in result.cases[step[1]]:
                result.cases[step[1]][k] = event
