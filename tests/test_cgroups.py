"""A cgroup per sandbox (autograder.cgroups), and the sandbox's own uid (autograder.sandbox)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from autograder import cgroups
from autograder.cgroups import Cgroup
from autograder.sandbox import UID_BASE, UID_COUNT, clear_keyrings, sandbox_uid


def _fake_v2(root: Path) -> None:
    root.mkdir()
    (root / "cgroup.controllers").write_text("cpu memory pids\n")
    (root / "cgroup.subtree_control").write_text("")


def test_v2_limits_are_written_below_a_folder_of_our_own(tmp_path: Path) -> None:
    root = tmp_path / "cgroup"
    _fake_v2(root)
    original = Path.mkdir

    def mkdir(self: Path, *args, **kwargs) -> None:  # a real cgroupfs makes these files itself
        original(self, *args, **kwargs)
        if self.parent.name == "rlcourse-sandboxes" or self.name == "rlcourse-sandboxes":
            (self / "cgroup.subtree_control").write_text("")
            (self / "cgroup.procs").write_text("")

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(Path, "mkdir", mkdir)
        group = Cgroup.create("sandbox-1", 1 << 30, 112, root=root)
    assert group is not None and group.version == 2
    leaf = group.dirs[0]
    assert leaf.parent.name == "rlcourse-sandboxes"
    assert (leaf / "memory.max").read_text() == str(1 << 30)
    assert (leaf / "pids.max").read_text() == "112"
    assert (leaf / "memory.swap.max").read_text() == "0"
    assert "+memory" in (leaf.parent / "cgroup.subtree_control").read_text()
    assert group.procs_files == [str(leaf / "cgroup.procs")]


def test_no_cgroup_where_none_can_be_made(tmp_path: Path) -> None:
    assert Cgroup.create("x", 1 << 30, 10, root=tmp_path / "missing") is None


def test_own_paths_reads_both_hierarchies() -> None:
    text = "4:memory:/a/b\n8:pids:/c\n0::/user.slice/x\n"
    assert cgroups._own_paths(text) == {"memory": "/a/b", "pids": "/c", "": "/user.slice/x"}


@pytest.mark.skipif(os.geteuid() != 0, reason="creating cgroups needs root (or a delegated subtree)")
def test_a_real_cgroup_is_capped_and_removed() -> None:
    group = Cgroup.create(f"rlcourse-test-{os.getpid()}", 256 << 20, 20)
    if group is None:
        pytest.skip("no cgroup memory controller is writable on this machine")
    try:
        limit = next(d for d in group.dirs if (d / "memory.limit_in_bytes").exists() or (d / "memory.max").exists())
        name = "memory.limit_in_bytes" if group.version == 1 else "memory.max"
        assert int((limit / name).read_text()) == 256 << 20
    finally:
        group.remove()
    assert not any(d.exists() for d in group.dirs)


@pytest.mark.skipif(os.geteuid() != 0, reason="sandbox uids are used only when grading as root")
def test_consecutive_sandboxes_never_share_a_uid() -> None:
    with sandbox_uid() as first:
        pass
    with sandbox_uid() as second, sandbox_uid() as third:
        assert len({first, second, third}) == 3
    for uid in (first, second, third):
        assert uid is not None and UID_BASE <= uid < UID_BASE + UID_COUNT
    assert clear_keyrings(UID_BASE)
