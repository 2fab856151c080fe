"""Submissions as a zip file (an LMS "download all"): safe extraction into OUT.

The archive is checked entry by entry before anything is written: absolute paths, drive
letters and ``..`` components (zip-slip), symbolic links, more than ``max_files`` entries
or more than ``max_bytes`` uncompressed are refused with a :class:`UsageError` naming the
problem. Extraction goes to a temporary folder inside OUT that replaces ``OUT/submissions``
only once complete, so an interrupted extraction leaves nothing half-written behind.

After extraction, wrapper folders are looked through: a single top-level folder (the
download's name), a course folder holding nbgrader's ``submitted/``, and ``submitted/``
itself, until the folder holding one folder per student is found.
"""

from __future__ import annotations

import re
import shutil
import stat
import tempfile
import zipfile
from pathlib import Path, PurePosixPath

from autograder.course import UsageError

EXTRACT_DIR = "submissions"
"""``OUT/submissions``: where a zip of submissions is extracted (replaced on every run)."""
MAX_BYTES = 2 << 30
"""Default cap on the total uncompressed size of a submissions zip (2 GiB)."""
MAX_FILES = 50_000
"""Default cap on the number of entries of a submissions zip."""
JUNK = ("__MACOSX",)  # macOS resource forks, added by Finder's "Compress"
_DRIVE = re.compile(r"^[A-Za-z]:")
_CHUNK = 1 << 20


def is_zip(path: Path) -> bool:
    return path.is_file() and zipfile.is_zipfile(path)


def _safe_parts(name: str) -> tuple[str, ...] | None:
    """The path components of a zip entry, or None when it could escape the target."""
    name = name.replace("\\", "/")  # some Windows tools write backslashes
    if name.startswith("/") or _DRIVE.match(name):
        return None
    parts = tuple(p for p in PurePosixPath(name).parts if p not in ("", "."))
    if any(p == ".." for p in parts):
        return None
    return parts


def _open(archive: Path) -> zipfile.ZipFile:
    try:
        return zipfile.ZipFile(archive)
    except (OSError, zipfile.BadZipFile) as exc:
        raise UsageError(f"{archive}: not a readable zip file ({exc})") from None


def check_archive(archive: Path, *, max_bytes: int = MAX_BYTES, max_files: int = MAX_FILES) -> None:
    """Raise UsageError unless ``archive`` is safe to extract (nothing is written)."""
    with _open(archive) as zf:
        _plan(archive, zf, max_bytes, max_files)


def _plan(
    archive: Path, zf: zipfile.ZipFile, max_bytes: int, max_files: int
) -> list[tuple[zipfile.ZipInfo, tuple[str, ...]]]:
    entries = zf.infolist()
    if len(entries) > max_files:
        raise UsageError(
            f"{archive}: {len(entries)} entries, more than the limit of {max_files}; "
            "extract it yourself and pass the folder"
        )
    plan: list[tuple[zipfile.ZipInfo, tuple[str, ...]]] = []
    total = 0
    for info in entries:
        parts = _safe_parts(info.filename)
        if parts is None:
            raise UsageError(
                f"{archive}: unsafe entry {info.filename!r} (absolute path or '..'); refusing the archive"
            )
        if stat.S_ISLNK(info.external_attr >> 16):
            raise UsageError(f"{archive}: entry {info.filename!r} is a symbolic link; refusing the archive")
        if not parts or parts[0] in JUNK:
            continue
        total += info.file_size
        if total > max_bytes:
            raise UsageError(
                f"{archive}: more than {max_bytes / (1 << 20):g} MiB uncompressed, the limit; "
                "extract it yourself and pass the folder"
            )
        plan.append((info, parts))
    return plan


def extract_submissions(
    archive: Path, out: Path, lesson: str, *, max_bytes: int = MAX_BYTES, max_files: int = MAX_FILES
) -> Path:
    """Extract ``archive`` into ``out/submissions`` and return the folder of student folders."""
    with _open(archive) as zf:
        plan = _plan(archive, zf, max_bytes, max_files)
        out.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=f".{EXTRACT_DIR}-", dir=out))
        try:
            written = 0
            for info, parts in plan:
                target = staging.joinpath(*parts)
                if info.is_dir():
                    target.mkdir(parents=True, exist_ok=True)
                    continue
                target.parent.mkdir(parents=True, exist_ok=True)
                with zf.open(info) as src, open(target, "wb") as dst:
                    # The declared sizes were checked above; count again while writing in
                    # case an entry lies about its size.
                    while chunk := src.read(_CHUNK):
                        written += len(chunk)
                        if written > max_bytes:
                            raise UsageError(
                                f"{archive}: more than {max_bytes / (1 << 20):g} MiB uncompressed, the limit"
                            )
                        dst.write(chunk)
        except zipfile.BadZipFile as exc:
            shutil.rmtree(staging, ignore_errors=True)
            raise UsageError(f"{archive}: corrupt zip file ({exc})") from None
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise
    dest = out / EXTRACT_DIR
    if dest.exists():
        shutil.rmtree(dest)
    staging.rename(dest)
    return find_student_folders(dest, lesson)


def _is_student_folder(folder: Path, lesson: str) -> bool:
    wanted = f"{lesson}.ipynb"
    return (folder / wanted).is_file() or (folder / lesson / wanted).is_file()


def find_student_folders(root: Path, lesson: str, max_depth: int = 4) -> Path:
    """Look through wrapper folders down to the one that holds the student folders."""
    folder = root
    for _ in range(max_depth):
        entries = [p for p in folder.iterdir() if not p.name.startswith(".") and p.name not in JUNK]
        dirs = [p for p in entries if p.is_dir()]
        submitted = folder / "submitted"
        if submitted.is_dir() and not _is_student_folder(submitted, lesson):
            folder = submitted  # nbgrader's course layout: submitted/<student>/<lesson>/
            continue
        notebooks = [p for p in entries if p.is_file() and p.suffix == ".ipynb"]
        if len(dirs) == 1 and not notebooks and not _is_student_folder(dirs[0], lesson):
            folder = dirs[0]  # the download's top-level folder
            continue
        break
    return folder


__all__ = ["EXTRACT_DIR", "MAX_BYTES", "MAX_FILES", "extract_submissions", "find_student_folders", "is_zip"]
