"""A control group per sandbox: all the memory a student can hold, in one number.

rlimits bound each process's address space, but not what outlives or escapes it: files in
the sandbox's tmpfs, ``memfd``s, SysV shared memory, page cache, and the same again in every
process a fork makes. The kernel charges all of these to the memory cgroup of the process
that allocated them, so one cgroup per sandbox, with ``memory.max`` (v2) or
``memory.limit_in_bytes`` (v1), caps them together; ``pids.max`` caps its tasks; and killing
every task of the group then removing it leaves nothing behind.

Creating cgroups needs root (or a delegated subtree). Where none can be made the grader
warns once and relies on the rlimits and tmpfs sizes alone (autograder.sandbox).
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
from pathlib import Path

ROOT = Path("/sys/fs/cgroup")


def _own_paths(proc_cgroup: str) -> dict[str, str]:
    """Controller (or ``""`` for the unified hierarchy) → this process's cgroup path."""
    out: dict[str, str] = {}
    for line in proc_cgroup.splitlines():
        parts = line.split(":", 2)
        if len(parts) != 3:
            continue
        _, controllers, path = parts
        if not controllers:
            out[""] = path
        for name in controllers.split(","):
            out[name] = path
    return out


class Cgroup:
    """One sandbox's cgroup: memory and tasks capped, killed and removed as a whole."""

    def __init__(self, dirs: list[Path], version: int) -> None:
        self.dirs = dirs
        """The cgroup's folders (v1: one per controller hierarchy; v2: one)."""
        self.version = version

    @property
    def procs_files(self) -> list[str]:
        """Where a process writes its pid to join (done between fork and exec)."""
        return [str(d / "cgroup.procs") for d in self.dirs]

    @classmethod
    def create(cls, name: str, memory_bytes: int, tasks: int, root: Path = ROOT) -> Cgroup | None:
        """A new cgroup named ``name`` below this process's own, or None where none can be made."""
        try:
            own = _own_paths(Path("/proc/self/cgroup").read_text())
        except OSError:
            return None
        v2 = root / "cgroup.controllers"
        if v2.is_file():  # the unified hierarchy only
            return cls._create_v2(root, own.get("", "/"), name, memory_bytes, tasks)
        memory, pids = root / "memory", root / "pids"
        if (memory / "memory.limit_in_bytes").is_file() or (memory / "cgroup.procs").is_file():
            return cls._create_v1(memory, pids, own, name, memory_bytes, tasks)
        return None

    @classmethod
    def _create_v1(cls, memory: Path, pids: Path, own: dict[str, str], name: str, memory_bytes: int,
                   tasks: int) -> Cgroup | None:
        dirs: list[Path] = []
        try:
            mem = memory / own.get("memory", "/").lstrip("/") / name
            mem.mkdir()
            dirs.append(mem)
            (mem / "memory.limit_in_bytes").write_text(str(memory_bytes))
            swap = mem / "memory.memsw.limit_in_bytes"
            if swap.is_file():  # no swap either: RAM + swap capped at the same number
                with contextlib.suppress(OSError):
                    swap.write_text(str(memory_bytes))
            if (pids / "cgroup.procs").is_file():
                task_dir = pids / own.get("pids", "/").lstrip("/") / name
                task_dir.mkdir()
                dirs.append(task_dir)
                (task_dir / "pids.max").write_text(str(tasks))
        except OSError:
            cls(dirs, 1).remove()
            return None
        return cls(dirs, 1)

    @classmethod
    def _create_v2(cls, root: Path, own: str, name: str, memory_bytes: int, tasks: int) -> Cgroup | None:
        # A v2 cgroup with processes cannot enable controllers for children ("no internal
        # processes"), so the sandbox goes below a folder of its own: under our cgroup when
        # that works (a delegated subtree), else under the hierarchy's root.
        for parent in (root / own.lstrip("/"), root):
            holder = parent / "rlcourse-sandboxes"
            try:
                holder.mkdir(exist_ok=True)
                for folder in (parent, holder):
                    enabled = (folder / "cgroup.subtree_control").read_text().split()
                    wanted = [c for c in ("memory", "pids") if c not in enabled]
                    if wanted:
                        (folder / "cgroup.subtree_control").write_text(" ".join(f"+{c}" for c in wanted))
                leaf = holder / name
                leaf.mkdir()
            except OSError:
                continue
            group = cls([leaf], 2)
            try:
                (leaf / "memory.max").write_text(str(memory_bytes))
                with contextlib.suppress(OSError):
                    (leaf / "memory.swap.max").write_text("0")
                (leaf / "pids.max").write_text(str(tasks))
            except OSError:
                group.remove()
                continue
            return group
        return None

    def pids(self) -> set[int]:
        out: set[int] = set()
        for path in self.procs_files:
            with contextlib.suppress(OSError, ValueError):
                out |= {int(x) for x in Path(path).read_text().split()}
        return out

    def peak_bytes(self) -> int | None:
        """The most memory the group held (None where the kernel does not say)."""
        for d in self.dirs:
            for name in ("memory.max_usage_in_bytes", "memory.peak"):
                with contextlib.suppress(OSError, ValueError):
                    return int((d / name).read_text().split()[0])
        return None

    def kill(self) -> None:
        """Kill every task in the group, and wait until it is empty."""
        if self.version == 2:
            with contextlib.suppress(OSError):
                (self.dirs[0] / "cgroup.kill").write_text("1")
        deadline = time.monotonic() + 10
        while (left := self.pids()) and time.monotonic() < deadline:
            for pid in left:
                with contextlib.suppress(OSError):
                    os.kill(pid, signal.SIGKILL)
            time.sleep(0.02)

    def remove(self) -> None:
        self.kill()
        for d in reversed(self.dirs):
            for _ in range(50):  # a just-killed task may take a moment to leave the group
                try:
                    d.rmdir()
                    break
                except FileNotFoundError:
                    break
                except OSError:
                    time.sleep(0.02)


__all__ = ["Cgroup"]
