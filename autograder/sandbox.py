"""Run the harness (autograder/harness.py) on one submission inside an OS-level sandbox.

Mechanisms, all from the OS (no Docker):

- a snapshot of the submission folder (autograder.intake: regular files only, outputs
  stripped), which the harness copies into the only writable places: size-capped tmpfs
  mounts under bubblewrap, a private temp folder otherwise;
- its own session / process group, killed as a whole (and, under bubblewrap, its own PID
  namespace: when the sandbox's init dies the kernel kills every process left in it, so
  background processes cannot outlive grading);
- a control group per sandbox where one can be made (autograder.cgroups): every byte of
  memory it holds (processes, tmpfs files, memfds, shared memory) and every task capped
  together, and killed together at the end;
- rlimits: CPU seconds, address space, processes, open files, file size, POSIX message
  queues, no core dumps; a wall-clock watchdog per step (cell or question) and per
  submission; output captured to a log whose size the file-size limit bounds;
- network: a new network namespace (no interfaces but a down loopback), plus an audit
  hook in the harness; a new IPC namespace (SysV shared memory and semaphores);
- a fresh unprivileged uid per sandbox when started as root, never the previous student's,
  its kernel keyrings cleared after it (keyrings are per uid and outlive processes);
- with ``bwrap`` (bubblewrap) on PATH: a mount namespace holding read-only binds of the
  system, the Python installation, the venv and the rlcourse package (for scoring, the
  *scoring view* of it, autograder.withhold, with the reference implementations withheld),
  plus the harness file, tmpfs home, work folder and /tmp. The course (solutions/,
  lessons/), OUT with the gradebook, the grading specs in autograder/ and the other
  submissions are simply not there.

Without bwrap (macOS, minimal containers) the same rlimits, process group, uid drop (when
the interpreter is reachable by an unprivileged user), namespaces (when allowed) and the
scoring view (first on sys.path) apply, with a warning that course files stay readable to
student code.

The grader drives the harness step by step and restarts it after a crash or a timeout,
skipping the step that failed, so a segfault in one question costs only that question.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import itertools
import json
import os
import platform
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

from autograder.cgroups import Cgroup

HARNESS = Path(__file__).with_name("harness.py")
SANDBOX_ROOT = "/sandbox"
UID_BASE = 61000
UID_COUNT = 2048
"""Sandbox uids rotate through UID_BASE … UID_BASE + UID_COUNT − 1: consecutive students
never share one."""
LOCK_DIR = Path(tempfile.gettempdir()) / "rlcourse-sandbox-uids"
SYSTEM_DIRS = ("/usr", "/bin", "/sbin", "/lib", "/lib32", "/lib64", "/etc")
CLONE_NEWUSER, CLONE_NEWNET, CLONE_NEWIPC = 0x10000000, 0x40000000, 0x08000000
SANDBOX_MODES = ("auto", "bwrap", "none")
MAX_EVENT_BYTES = 64 << 20
"""One event from the courier (its payload is capped at 48 MiB inside the sandbox)."""
MAX_SESSION_BYTES = 128 << 20
"""All events of one harness process: past this it counts as a crash of the current step."""
COPY_BYTES = 80 << 20
"""The file-size limit while the harness copies the submission in (its files were capped at
64 MiB by autograder.intake); lowered to ``Limits.file_bytes`` before student code runs."""
# keyctl(2) by architecture: the one system call this module makes by number.
_KEYCTL = {"x86_64": 250, "aarch64": 219, "arm64": 219}
KEYCTL_CLEAR, KEY_SPEC_USER_KEYRING, KEY_SPEC_USER_SESSION_KEYRING = 7, -4, -5


QUESTIONS_ENV = "RLCOURSE_QUESTIONS"
"""Names the lesson's question file inside the sandbox (autograder.visible reads it)."""


class SandboxWarning(UserWarning):
    """The sandbox is weaker than intended (no bubblewrap, no uid drop, no cgroup)."""


@dataclass(frozen=True)
class Limits:
    step_seconds: float = 120.0
    """Wall time of one cell or one question's hidden cases."""
    total_seconds: float = 900.0
    """Wall time of the whole submission, restarts included."""
    cpu_seconds: int = 600
    memory_bytes: int = 3 << 30
    """Address space of one process (RLIMIT_AS)."""
    group_memory_bytes: int = 1536 << 20
    """Everything the sandbox holds together (its cgroup): processes, tmpfs files, memfds."""
    processes: int = 96
    open_files: int = 256
    file_bytes: int = 16 << 20
    scratch_bytes: int = 128 << 20
    """Size of each writable tmpfs (the work folder, /tmp, the home folder)."""


@dataclass
class Question:
    """A question as the harness sees it: the function name, the encoded hidden cases and
    the stand-ins (autograder.withhold.standin) to put in place while they run."""

    grade_id: str
    function: str
    cases: list[dict[str, Any]]
    standins: list[dict[str, Any]] = field(default_factory=list)


@dataclass
class HarnessResult:
    mode: str
    cells: dict[int, dict[str, Any]] = field(default_factory=dict)
    """Cell index → ``{"error", "out"}`` as the runner reported them (untrusted text), or
    ``{"error": "crashed ..."}`` / ``{"error": "timeout ..."}``."""
    cases: dict[str, dict[int, dict[str, Any]]] = field(default_factory=dict)
    """grade_id → case index → the runner's payload (untrusted, parsed JSON)."""
    problems: dict[str, str] = field(default_factory=dict)
    """grade_id → ``timeout`` / ``crashed`` / ``not_started`` for questions whose cases did
    not all come back (``not_started``: the notebook never got as far as the questions)."""
    attempts: int = 0
    notes: list[str] = field(default_factory=list)
    ready: bool = False
    """The harness got past the last cell (so a run with no questions is complete)."""
    peak_bytes: int | None = None
    """The most memory the sandbox's cgroup held, when there was one."""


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
        # No user namespace as root: the harness then drops to a real unprivileged uid of its
        # own, which the process-count limit applies to (root-mapped uids are exempt).
        return ["--unshare-ipc", "--unshare-pid", "--unshare-net", "--unshare-uts", "--unshare-cgroup-try"]
    return ["--unshare-all"]


# --------------------------------------------------------------------------- uids


@contextlib.contextmanager
def sandbox_uid() -> Iterator[int | None]:
    """A fresh unprivileged uid for one sandbox, when running as root; else None.

    Uids rotate (a counter under a lock), so the next student never gets the uid the last
    one had: what a uid keeps in the kernel beyond its processes (keyrings) cannot pass from
    one student to the next, and is cleared when the sandbox ends. A uid's lock file is held
    while its sandbox runs, so concurrent sandboxes never share one either.
    """
    if os.geteuid() != 0:
        yield None
        return
    LOCK_DIR.mkdir(mode=0o700, exist_ok=True)
    held = None
    with open(LOCK_DIR / "next", "a+") as counter:
        fcntl.flock(counter, fcntl.LOCK_EX)
        counter.seek(0)
        text = counter.read().strip()
        start = int(text) if text.isdigit() else 0
        for n in ((start + i) % UID_COUNT for i in range(UID_COUNT)):
            fh = open(LOCK_DIR / f"{n}.lock", "w")  # noqa: SIM115 (held for the whole run)
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                fh.close()
                continue
            held = (n, fh)
            counter.seek(0)
            counter.truncate()
            counter.write(str((n + 1) % UID_COUNT))
            break
    if held is None:
        raise RuntimeError("no free sandbox uid")
    n, fh = held
    try:
        yield UID_BASE + n
    finally:
        _kill_uid(UID_BASE + n)
        clear_keyrings(UID_BASE + n)
        with contextlib.suppress(OSError):
            os.unlink(LOCK_DIR / f"{n}.lock")
        fh.close()


def clear_keyrings(uid: int) -> bool:
    """Empty ``uid``'s user and user-session keyrings (they outlive its processes); True when
    done. Done in a forked child that becomes ``uid``: only a keyring's owner may clear it."""
    number = _KEYCTL.get(platform.machine())
    if number is None or os.geteuid() != 0:
        return False
    syscall = ctypes.CDLL(None, use_errno=True).syscall
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child reports only through its exit status
        try:
            os.setgroups([])
            os.setgid(uid)
            os.setuid(uid)
            for ring in (KEY_SPEC_USER_KEYRING, KEY_SPEC_USER_SESSION_KEYRING):
                syscall(ctypes.c_long(number), ctypes.c_long(KEYCTL_CLEAR), ctypes.c_long(ring))
        finally:
            os._exit(0)
    _, status = os.waitpid(pid, 0)
    return os.waitstatus_to_exitcode(status) == 0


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
    """Can an unprivileged user read ``path`` (every ancestor searchable by others)?"""
    path = path.resolve()
    for part in [*path.parents, path]:
        try:
            mode = part.stat().st_mode
        except OSError:
            return False
        if not mode & 0o001 and part != path:
            return False
    return bool(path.stat().st_mode & 0o005)


# --------------------------------------------------------------------------- cgroups


_CGROUP_NAMES = itertools.count()
_NO_CGROUP_WARNED = False


@contextlib.contextmanager
def sandbox_cgroup(limits: Limits) -> Iterator[Cgroup | None]:
    """A cgroup for one sandbox (None where none can be made, with a warning once)."""
    global _NO_CGROUP_WARNED
    group = Cgroup.create(f"rlcourse-{os.getpid()}-{next(_CGROUP_NAMES)}", limits.group_memory_bytes,
                          limits.processes + 16)
    if group is None and not _NO_CGROUP_WARNED and os.geteuid() == 0:
        _NO_CGROUP_WARNED = True
        warnings.warn("no memory cgroup could be created: memory that student code keeps in files and "
                      "memfds is bounded only by the per-process limits", SandboxWarning, stacklevel=3)
    try:
        yield group
    finally:
        if group is not None:
            group.remove()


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


def _package_dir(name: str) -> Path:
    return Path(__import__(name).__file__).resolve().parent


def _bwrap_command(submission: Path, limits: Limits, view: Path | None, fonts: Path | None,
                   questions_file: Path | None = None) -> list[str]:
    cmd = [shutil.which("bwrap") or "bwrap", *_unshare_flags(), "--die-with-parent", "--new-session"]
    for d in SYSTEM_DIRS:
        if Path(d).exists():
            cmd += ["--ro-bind", d, d]
    cmd += ["--proc", "/proc", "--dev", "/dev"]
    cmd += ["--perms", "1777", "--size", str(limits.scratch_bytes), "--tmpfs", "/tmp"]
    made: set[str] = {"/"}
    binds = _python_binds()
    for path in binds:
        for parent in reversed(Path(path).parents):
            if str(parent) not in made:
                cmd += ["--perms", "0755", "--dir", str(parent)]
                made.add(str(parent))
        cmd += ["--ro-bind", path, path]
    if view is not None:  # over the real package: the references are not there to be read
        cmd += ["--ro-bind", str(view), str(_package_dir("rlcourse"))]
    grading = _package_dir("autograder")
    if questions_file is not None:  # the visible checks speak: the question file and its imports
        if not any(grading.is_relative_to(b) for b in binds):
            cmd += ["--ro-bind", str(grading), str(grading)]
    elif any(grading.is_relative_to(b) for b in binds):  # a non-editable install: hide the specs
        cmd += ["--size", "4096", "--tmpfs", str(grading), "--remount-ro", str(grading)]
    cmd += ["--perms", "0755", "--dir", SANDBOX_ROOT]
    cmd += ["--ro-bind", str(HARNESS), f"{SANDBOX_ROOT}/harness.py"]
    cmd += ["--ro-bind", str(submission), f"{SANDBOX_ROOT}/submission"]
    if fonts is not None:
        cmd += ["--ro-bind", str(fonts), f"{SANDBOX_ROOT}/fonts"]
    if questions_file is not None:
        cmd += ["--ro-bind", str(Path(questions_file).resolve()), f"{SANDBOX_ROOT}/questions.py"]
    cmd += ["--perms", "1777", "--size", str(limits.scratch_bytes), "--tmpfs", f"{SANDBOX_ROOT}/work"]
    cmd += ["--perms", "1777", "--size", str(limits.scratch_bytes), "--tmpfs", "/home/student"]
    cmd += ["--chdir", f"{SANDBOX_ROOT}/work"]
    return cmd


def build_font_cache(dest: Path) -> Path | None:
    """matplotlib's font list, built once in ``dest`` for every sandbox of a grading run: a
    sandbox starts with an empty MPLCONFIGDIR, and building the list there costs each one
    about 0.7 s. None when it could not be built (matplotlib then builds its own)."""
    dest.mkdir(parents=True, exist_ok=True)
    if not any(dest.glob("fontlist-*.json")):
        env = {**os.environ, "MPLCONFIGDIR": str(dest), "MPLBACKEND": "Agg"}
        with contextlib.suppress(OSError, subprocess.SubprocessError):
            subprocess.run([sys.executable, "-I", "-c", "import matplotlib.font_manager"], env=env,
                           capture_output=True, timeout=300, check=False)
    caches = sorted(dest.glob("fontlist-*.json"))
    for path in caches:
        os.chmod(path, 0o644)
    os.chmod(dest, 0o755)
    return dest if caches else None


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


def _preexec(limits: Limits, unshare: bool, group: Cgroup | None) -> Any:
    procs_files = group.procs_files if group is not None else []

    def apply() -> None:
        # Runs in the child between fork and exec (its own session already).
        for path in procs_files:  # join the sandbox's cgroup: everything it starts is in it
            with open(path, "w") as fh:
                fh.write(str(os.getpid()))
        if unshare:
            libc = ctypes.CDLL(None, use_errno=True)
            flags = CLONE_NEWNET | CLONE_NEWIPC
            libc.unshare(flags if os.geteuid() == 0 else CLONE_NEWUSER | flags)  # refused where disabled
        cpu = int(limits.cpu_seconds)
        resource.setrlimit(resource.RLIMIT_CPU, (cpu, cpu + 5))
        resource.setrlimit(resource.RLIMIT_AS, (limits.memory_bytes, limits.memory_bytes))
        resource.setrlimit(resource.RLIMIT_FSIZE, (limits.file_bytes, max(limits.file_bytes, COPY_BYTES)))
        resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
        resource.setrlimit(resource.RLIMIT_NOFILE, (limits.open_files, limits.open_files))
        resource.setrlimit(resource.RLIMIT_MSGQUEUE, (0, 0))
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


def parse_payload(data: Any) -> dict[str, Any]:
    """A runner's payload (JSON text, untrusted) as a dict; ``{"garbage": True}`` otherwise."""
    if not isinstance(data, str):
        return {"garbage": True}
    try:
        value = json.loads(data)
    except (ValueError, RecursionError):
        return {"garbage": True}
    return value if isinstance(value, dict) else {"garbage": True}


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
        self.read_bytes = 0

    def send(self, message: dict[str, Any]) -> bool:
        try:
            assert self.proc.stdin is not None
            self.proc.stdin.write((json.dumps(message) + "\n").encode())
            self.proc.stdin.flush()
            return True
        except (BrokenPipeError, OSError):
            return False

    def next_event(self, deadline: float) -> dict[str, Any] | str:
        """The next event, or ``"eof"`` / ``"timeout"``. At most MAX_EVENT_BYTES per event and
        MAX_SESSION_BYTES in all are read; past either the session counts as crashed."""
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
            self.read_bytes += len(chunk)
            self.buffer += chunk
            if len(self.buffer) > MAX_EVENT_BYTES or self.read_bytes > MAX_SESSION_BYTES:
                self.buffer = b""
                return "eof"
        line, self.buffer = self.buffer.split(b"\n", 1)
        try:
            event = json.loads(line)
        except (ValueError, RecursionError):
            return "eof"  # the courier writes only valid lines: the session is broken
        return event if isinstance(event, dict) else "eof"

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


def uses_torch(encoded_case: dict[str, Any]) -> bool:
    """Does a hidden case (as encoded for the harness) hold a tensor, a network or a torch
    generator?"""
    text = json.dumps(encoded_case)
    return any(f'"{key}"' in text for key in ("__tensor__", "__torch_rng__", "__module__"))


def run_harness(
    cells: list[dict[str, Any]],
    questions: list[Question],
    submission_dir: Path | None,
    log_path: Path,
    limits: Limits,
    mode: str = "auto",
    view: Path | None = None,
    fonts: Path | None = None,
    as_grader: bool = True,
    forbidden: list[dict[str, Any]] | None = None,
    questions_file: Path | None = None,
) -> HarnessResult:
    """Execute ``cells`` then call each question's function on its cases, in the sandbox.

    ``view``: the scoring view of rlcourse (autograder.withhold.build_view) to put in place of
    the real package, for a run that scores hidden cases. ``fonts``: a folder holding
    matplotlib's font list (:func:`build_font_cache`), copied into the sandbox's config folder.
    ``as_grader=False`` (``rlcourse check``, a student's own code on their own machine): no
    uid of its own and no cgroup, whoever runs it; the limits and namespaces stay.
    ``forbidden``: functions trapped before any cell runs (autograder.harness.forbid).
    ``questions_file``: the lesson's question file, for runs whose test cells' ``check(name)``
    should speak (``rlcourse check``, the feedback's rerun; never a scoring run, whose
    ``rlcourse`` holds a silent ``checker``): readable in the sandbox, named in
    ``$RLCOURSE_QUESTIONS`` (autograder.visible).
    """
    if questions_file is not None and view is not None:
        raise ValueError("a scoring run (with the scoring view) shows no visible checks")
    mode = resolve_mode(mode)
    result = HarnessResult(mode)
    started = time.monotonic()
    skip: set[int] = set()
    pending = [q.grade_id for q in questions]
    by_id = {q.grade_id: q for q in questions}
    with contextlib.ExitStack() as stack:
        scratch = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="rlcourse-sandbox-")))
        uid = stack.enter_context(sandbox_uid()) if as_grader else None
        group = stack.enter_context(sandbox_cgroup(limits)) if as_grader else None
        submission = scratch / "submission"
        if submission_dir is not None:
            shutil.copytree(submission_dir, submission, symlinks=True, ignore=shutil.ignore_patterns(".*"))
        else:
            submission.mkdir()
        path_first: str | None = None
        fonts_in = None
        if mode == "bwrap":
            cmd = _bwrap_command(submission, limits, view, fonts, questions_file)
            cmd += [sys.executable, "-I", "-W", "ignore", f"{SANDBOX_ROOT}/harness.py"]
            env = _environment("/home/student", "/tmp")
            if questions_file is not None:
                env[QUESTIONS_ENV] = f"{SANDBOX_ROOT}/questions.py"
            workdir, sub_in, cwd = f"{SANDBOX_ROOT}/work", f"{SANDBOX_ROOT}/submission", str(scratch)
            fonts_in = f"{SANDBOX_ROOT}/fonts" if fonts is not None else None
        else:
            work = scratch / "work"
            work.mkdir()
            tool = scratch / "harness.py"
            shutil.copyfile(HARNESS, tool)
            if uid is not None and not _reachable_by_others(Path(sys.executable)):
                result.notes.append("the grader's Python cannot be run by an unprivileged user here, so the "
                                    "notebook ran with the grader's own permissions")
                uid = None
            if view is not None:
                # Without a mount namespace the view goes first on sys.path (a copy the sandbox
                # uid can read); code that loads rlcourse's files by path is not stopped.
                shutil.copytree(view, scratch / "view" / "rlcourse")
                path_first = str(scratch / "view")
            for path in (scratch, work):
                os.chmod(path, 0o711 if path == scratch else 0o777)
            cmd = [sys.executable, "-I", "-W", "ignore", str(tool)]
            env = _environment(str(work), str(work))
            if questions_file is not None:
                env[QUESTIONS_ENV] = str(Path(questions_file).resolve())
            workdir, sub_in, cwd = str(work), str(submission), str(work)
            if fonts is not None:
                shutil.copytree(fonts, scratch / "fonts")
                fonts_in = str(scratch / "fonts")
        with open(log_path, "ab") as log:
            while (pending or not result.ready) and time.monotonic() - started < limits.total_seconds:
                result.attempts += 1
                setup = {
                    "cells": [dict(c, skip=i in skip) for i, c in enumerate(cells)],
                    "uid": uid,
                    "workdir": workdir,
                    "submission": sub_in,
                    "file_bytes": limits.file_bytes,
                    "path_first": path_first,
                    "fonts": fonts_in,
                    # torch is taken before any cell runs when a hidden input or result may be a tensor
                    "torch": any(uses_torch(c) for q in questions for c in q.cases),
                    "mplconfig": env["MPLCONFIGDIR"],
                    "forbidden": forbidden or [],
                }
                session = _Session(cmd, env, cwd, log, _preexec(limits, unshare=mode == "none", group=group))
                try:
                    _drive(session, setup, pending, by_id, skip, result, started, limits)
                finally:
                    session.close()
                if result.attempts > len(cells) + len(questions) + 1:
                    break
        if group is not None:
            result.peak_bytes = group.peak_bytes()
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
    """Run one harness process until it finishes, crashes or overruns a step.

    The courier frames every event (autograder/harness.py), so an event that is not the one
    due at this point means the session is broken; it is treated as a crash of the step."""

    def deadline() -> float:
        return min(time.monotonic() + limits.step_seconds, started + limits.total_seconds)

    if not session.send(setup):
        return
    due_cells = [i for i, c in enumerate(setup["cells"]) if not c.get("skip")]
    # ("start", None) → ("cell", i) while cell i runs → ("after", i) once it reported →
    # … → ("question", grade_id) while a question's cases run
    step: tuple[str, Any] = ("start", None)
    until = deadline()
    while True:
        event = session.next_event(until)
        ev = event.get("ev") if isinstance(event, dict) else None
        between = step[0] in ("start", "after")
        expected = (
            (ev == "cell" and between and bool(due_cells) and event.get("i") == due_cells[0]
             and event.get("phase") == "start")
            or (ev == "cell" and step == ("cell", event.get("i")) and event.get("phase") == "end")
            or (ev == "ready" and between and not due_cells)
            or (ev in ("case", "qend") and step[0] == "question" and event.get("q") == step[1])
        )
        if not expected:  # eof (crash, exit), timeout, or a broken session: blame the current step
            what = "timeout" if event == "timeout" else "crashed"
            kind, where = step
            if kind in ("cell", "after"):  # a cell, or what it left running, ended the process
                skip.add(where)
                why = "ran too long" if what == "timeout" else "ended the process"
                result.cells[where] = {"error": f"{what} (the cell {why})"}
            elif kind == "question":
                result.problems[where] = what
                pending.remove(where)
            else:  # before the first cell: the notebook could not be started at all
                for gid in list(pending):
                    result.problems[gid] = "not_started"
                pending.clear()
            return
        if ev == "cell" and event["phase"] == "start":
            step, until = ("cell", event["i"]), deadline()
        elif ev == "cell":
            result.cells[event["i"]] = parse_payload(event.get("data"))
            due_cells.pop(0)
            step = ("after", event["i"])
        elif ev == "case":
            k = event.get("k")
            gid = step[1]
            if isinstance(k, int) and 0 <= k < len(by_id[gid].cases) and k not in result.cases[gid]:
                result.cases[gid][k] = parse_payload(event.get("data"))
        if ev in ("ready", "qend"):
            result.ready = True
            if ev == "qend":
                pending.remove(step[1])
            if not pending:
                session.send({"done": True})
                return
            q = by_id[pending[0]]
            result.cases[q.grade_id] = {}
            step, until = ("question", q.grade_id), deadline()
            if not session.send({"q": q.grade_id, "fn": q.function, "cases": q.cases, "standins": q.standins}):
                continue  # the read that follows sees eof
