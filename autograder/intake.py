"""Reading a class's submissions: no link followed, every failure one student's status.

Everything under SUBMISSIONS is untrusted, including the folder names. The grader runs as
the instructor (often root), so it must never be talked into reading something the student
did not submit (a symlink to ``solutions/`` or to a peer's notebook), and no submission may
stop the others: a malformed notebook, a huge number, deep nesting, invalid UTF-8, a FIFO,
or a 300-character folder name each becomes that student's status.

- Every entry is examined with ``lstat`` and opened with ``O_NOFOLLOW | O_NONBLOCK``: a
  symbolic link anywhere in a student's folder refuses the submission (``link_refused``),
  and only regular files are read (``unsupported_file`` for FIFOs, sockets, devices).
- The notebook is read once, size-capped (``too_large``), parsed with bounds on nesting
  and on integer length, checked by nbformat and for duplicate ``grade_id``s
  (``malformed_notebook``), and kept in memory with its outputs stripped: outputs are never
  executed, so their size costs nothing.
- The folder given to the sandbox is a snapshot made here (regular files only, hidden
  entries left out, the notebook stripped), capped in files and bytes.

Student ids are folder names; one that nbgrader cannot use as an id (odd characters, too
long) is graded as ``invalid_student_id`` and shown escaped (:func:`display_id`), with
records and feedback stored under a name derived from its hash (:func:`record_key`).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import stat
import unicodedata
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

MAX_NOTEBOOK_BYTES = 128 << 20
"""A notebook larger than this is not read (status ``too_large``); outputs are stripped, so
only plots and other outputs make a notebook this large."""
MAX_FOLDER_BYTES = 64 << 20
"""Files beside the notebook, copied into the sandbox: at most this many bytes in all..."""
MAX_FOLDER_FILES = 2000
"""... and this many files."""
MAX_WALKED = 20_000
"""Entries of a student folder examined at most (a folder of a million files is refused)."""
MAX_ID_LENGTH = 100
MAX_JSON_DEPTH = 64
"""Nesting of a notebook's JSON (notebooks written by Jupyter stay below 15)."""
MAX_INT_DIGITS = 30
"""Integers in a notebook's JSON (execution counts, ids) are short; a longer one is refused."""
MAX_SHOWN = 200
"""Characters of student-controlled text kept where a person reads it (messages, ids)."""

STUDENT_ID = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.@+-]*")
"""Folder names nbgrader can use as a student id (its paths are globbed and regex-matched)."""


class Refused(Exception):
    """A submission that cannot be graded: ``status`` (for grades.csv) and a message."""

    def __init__(self, status: str, message: str) -> None:
        super().__init__(message)
        self.status = status
        self.message = message


# --------------------------------------------------------------------------- text shown to people


_INVISIBLE = {"Cc", "Cf", "Cs", "Co", "Cn"}  # control, format (bidi overrides), surrogates, private, unassigned


def printable(text: object, limit: int = MAX_SHOWN, keep_newlines: bool = False) -> str:
    """``text`` safe to print on a terminal or put in a record: control and format characters
    (ANSI/OSC escapes, bidi overrides, lone surrogates) become ``\\x..``/``\\u....`` escapes,
    and it is cut to ``limit`` characters."""
    out: list[str] = []
    size = 0
    for ch in str(text):
        if keep_newlines and ch in "\n\t":
            piece = ch
        elif unicodedata.category(ch) in _INVISIBLE:
            code = ord(ch)
            piece = f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}" if code < 0x10000 else f"\\U{code:08x}"
        else:
            piece = ch
        if size + len(piece) > limit:
            out.append("…")
            break
        out.append(piece)
        size += len(piece)
    return "".join(out)


def display_id(name: str) -> str:
    """The student id as shown in grades.csv and on the terminal: the folder name when it is
    a usable id, else an escaped, shortened form that still tells the instructor which folder
    it was (and stays unique through a hash of the full name)."""
    if is_valid_id(name):
        return name
    raw = os.fsencode(name)
    shown = printable(raw.decode("utf-8", "backslashreplace"), 60)
    if shown[:1] in ("=", "+", "-", "@"):  # a spreadsheet opening grades.csv would run it as a formula
        shown = "'" + shown
    return f"{shown}#{hashlib.sha256(raw).hexdigest()[:8]}"


def is_valid_id(name: str) -> bool:
    return len(name) <= MAX_ID_LENGTH and STUDENT_ID.fullmatch(name) is not None


def record_key(student_id: str) -> str:
    """The file name stem for a student's feedback page and result record: the id itself when
    valid, else ``invalid-<hash>`` (a long or odd name must not become a file name)."""
    if is_valid_id(student_id):
        return student_id
    return "invalid-" + hashlib.sha256(student_id.encode("utf-8", "surrogatepass")).hexdigest()[:16]


# --------------------------------------------------------------------------- files, without links


def read_regular(path: Path, limit: int, what: str) -> bytes:
    """The bytes of ``path``, which must be a regular file and not a link, at most ``limit``."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as exc:
        if os.path.islink(path):
            raise Refused("link_refused", f"{what} is a symbolic link; submit the file itself") from None
        raise Refused("unreadable", f"{what} could not be read ({exc.strerror})") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise Refused("unsupported_file", f"{what} is not a regular file")
        if info.st_size > limit:
            raise Refused("too_large", f"{what} is {info.st_size / (1 << 20):.0f} MiB, over the limit of "
                                       f"{limit / (1 << 20):.0f} MiB")
        chunks, size = [], 0
        while chunk := os.read(fd, 1 << 20):
            size += len(chunk)
            if size > limit:  # grew while being read
                raise Refused("too_large", f"{what} is over the limit of {limit / (1 << 20):.0f} MiB")
            chunks.append(chunk)
        return b"".join(chunks)
    finally:
        os.close(fd)


def walk_regular_files(folder: Path, label: str) -> Iterator[tuple[str, os.stat_result]]:
    """(path relative to ``folder``, lstat) of every regular file below it, hidden entries
    (``.git``, ``.ipynb_checkpoints``) left out; a link or special file refuses the folder."""
    stack = [""]
    walked = 0
    while stack:
        rel = stack.pop()
        try:
            with os.scandir(folder / rel if rel else folder) as entries:
                listing = sorted(entries, key=lambda e: e.name)
        except OSError as exc:
            raise Refused("unreadable", f"{label}/{printable(rel)} could not be read ({exc.strerror})") from None
        for entry in listing:
            walked += 1
            if walked > MAX_WALKED:
                raise Refused("too_large", f"{label} holds more than {MAX_WALKED} entries")
            if entry.name.startswith("."):
                continue
            path = f"{rel}/{entry.name}" if rel else entry.name
            info = entry.stat(follow_symlinks=False)
            if stat.S_ISLNK(info.st_mode):
                raise Refused("link_refused", f"{label}/{printable(path)} is a symbolic link; links are not "
                                              "accepted in a submission (submit the files themselves)")
            if stat.S_ISDIR(info.st_mode):
                stack.append(path)
            elif stat.S_ISREG(info.st_mode):
                yield path, info
            else:
                raise Refused("unsupported_file", f"{label}/{printable(path)} is not a regular file or folder")


# --------------------------------------------------------------------------- notebooks


def _bounded_int(text: str) -> int:
    if len(text.lstrip("-")) > MAX_INT_DIGITS:
        raise ValueError(f"an integer of {len(text)} digits")
    return int(text)


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"the key {printable(key, 40)!r} appears twice in one object")
        out[key] = value
    return out


def _check_depth_and_text(value: Any) -> None:
    """Iteratively (no recursion on untrusted depth): nesting ≤ MAX_JSON_DEPTH, and every
    string valid Unicode (json accepts lone surrogates like "\\ud800", UTF-8 cannot hold them)."""
    stack = [(value, 1)]
    while stack:
        item, depth = stack.pop()
        if depth > MAX_JSON_DEPTH:
            raise ValueError(f"nested deeper than {MAX_JSON_DEPTH} levels")
        if isinstance(item, dict):
            stack.extend((k, depth + 1) for k in item)
            stack.extend((v, depth + 1) for v in item.values())
        elif isinstance(item, list):
            stack.extend((v, depth + 1) for v in item)
        elif isinstance(item, str):
            try:
                item.encode("utf-8")
            except UnicodeEncodeError:
                raise ValueError("it holds text that is not valid Unicode (a lone surrogate)") from None


def parse_notebook(data: bytes, what: str = "the notebook") -> dict[str, Any]:
    """The notebook in ``data`` as plain JSON with its outputs stripped (:func:`strip_outputs`),
    or Refused("malformed_notebook", why)."""

    def refuse(why: str) -> Refused:
        return Refused("malformed_notebook", f"{what} {why}")

    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise refuse(f"is not UTF-8 text (byte {exc.start})") from None
    try:
        nb = json.loads(text, parse_int=_bounded_int, object_pairs_hook=_unique_keys)
        _check_depth_and_text(nb)
    except RecursionError:
        raise refuse(f"is not valid JSON (nested deeper than {MAX_JSON_DEPTH} levels)") from None
    except ValueError as exc:  # json.JSONDecodeError included
        raise refuse(f"is not valid JSON ({printable(exc, 120)})") from None
    if not isinstance(nb, dict) or not isinstance(nb.get("cells"), list) or "nbformat" not in nb:
        raise refuse("is JSON but not a Jupyter notebook")
    if nb.get("nbformat") != 4:
        raise refuse(f"has nbformat {printable(repr(nb.get('nbformat')), 20)}; open and save it in Jupyter "
                     "(nbformat 4)")
    if not all(isinstance(cell, dict) for cell in nb["cells"]):
        raise refuse("is not a valid notebook (a cell is not an object)")
    nb = strip_outputs(nb)  # outputs are never used: a broken one must not cost the student
    import warnings

    import nbformat

    try:
        with warnings.catch_warnings():  # nbformat warns about (and repairs) duplicate cell ids
            warnings.simplefilter("ignore")
            nbformat.validate(nbformat.from_dict(nb))
    except Exception as exc:  # nbformat raises several types for invalid notebooks
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise refuse(f"is not a valid notebook ({printable(first, 120)})") from None
    seen: set[str] = set()
    for index, cell in enumerate(nb["cells"]):
        meta = cell.get("metadata", {}).get("nbgrader")
        if meta is None:
            continue
        if not isinstance(meta, dict):
            raise refuse(f"has nbgrader metadata that is not an object (cell {index})")
        gid = meta.get("grade_id")
        if gid is None:
            continue
        if not isinstance(gid, str):
            raise refuse(f"has a grade_id that is not text (cell {index})")
        if gid in seen:
            # the first copy would be graded and another shown in code review: refuse both
            raise refuse(f"has two cells with grade_id {printable(gid, 60)!r}; delete the copy "
                         "(Edit > Undo Delete Cells can make one)")
        seen.add(gid)
    return nb


def strip_outputs(nb: dict[str, Any]) -> dict[str, Any]:
    """A copy of ``nb`` without outputs, execution counts or attachments: nothing the grader
    needs, and all that can make a notebook large."""
    cells = []
    for cell in nb["cells"]:
        cell = {k: v for k, v in cell.items() if k != "attachments"}
        if cell.get("cell_type") == "code":
            cell["outputs"], cell["execution_count"] = [], None
        cells.append(cell)
    return {**nb, "cells": cells}


# --------------------------------------------------------------------------- one student


@dataclass
class Submission:
    """One student's submission, read and checked."""

    student_id: str
    """As shown (:func:`display_id`)."""
    origin: Path
    """The student's folder, or for a flat download the notebook's file."""
    notebook: Path | None = None
    files: dict[str, Path] = field(default_factory=dict)
    """The regular files beside the notebook, by the name they get in the sandbox."""
    digest: str = ""
    """sha256 of the notebook's bytes as submitted."""
    stripped: bytes = b""
    """The notebook as graded: parsed, outputs stripped, re-serialised."""
    problem: tuple[str, str] | None = None
    """(status, message) when the submission cannot be graded at all."""
    lms_id: str = ""
    """The id the LMS download gave the student (Canvas user id, Moodle participant id,
    Gradescope SID or email), for importing totals.csv; empty for plain folders."""

    @property
    def key(self) -> str:
        return record_key(self.student_id)


def _read_notebook_into(sub: Submission, notebook: Path, wanted: str) -> None:
    data = read_regular(notebook, MAX_NOTEBOOK_BYTES, wanted)
    sub.notebook = notebook
    sub.digest = hashlib.sha256(data).hexdigest()
    sub.stripped = json.dumps(parse_notebook(data, wanted), ensure_ascii=False).encode("utf-8")
    size = sum(p.lstat().st_size for p in sub.files.values())
    if len(sub.files) > MAX_FOLDER_FILES or size > MAX_FOLDER_BYTES:
        raise Refused("too_large", f"the files beside {wanted} ({len(sub.files)} files, {size / (1 << 20):.0f} MiB) "
                                   f"are over the limit of {MAX_FOLDER_FILES} files and {MAX_FOLDER_BYTES >> 20} MiB: "
                                   "submit the notebook and the files it reads")


def read_submission(folder: Path, lesson: str, student_id: str | None = None, lms_id: str = "") -> Submission:
    """Examine ``folder`` (one student's) for ``lesson``'s notebook; never raises. The folder's
    name is the student id unless an LMS download says otherwise (``student_id``)."""
    name = folder.name if student_id is None else student_id
    sub = Submission(display_id(name), folder, lms_id=lms_id)
    try:
        if not is_valid_id(name):
            raise Refused("invalid_student_id",
                          f"folder name {printable(repr(name), 80)} is not usable as a student id (at most "
                          f"{MAX_ID_LENGTH} letters, digits and . _ @ + -, not starting with . @ + -)")
        wanted = f"{lesson}.ipynb"
        files = dict(walk_regular_files(folder, sub.student_id))
        rel = next((r for r in (wanted, f"{lesson}/{wanted}") if r in files), None)
        if rel is None:
            if files:
                shown = ", ".join(printable(p, 60) for p in sorted(files)[:5]) + (", …" if len(files) > 5 else "")
                raise Refused("missing_notebook", f"no {wanted} in the submission (found: {shown})")
            raise Refused("missing_notebook", f"the submission folder is empty (expected {wanted})")
        prefix = f"{lesson}/" if rel != wanted else ""
        sub.files = {p[len(prefix):]: folder / p for p in files if p != rel and p.startswith(prefix)}
        _read_notebook_into(sub, folder / rel, wanted)
    except Refused as exc:
        sub.problem = (exc.status, exc.message)
    except Exception as exc:  # anything unforeseen is still this student's problem only
        sub.problem = ("unreadable", f"the submission could not be read ({type(exc).__name__})")
    return sub


def snapshot(sub: Submission, dest: Path, lesson: str) -> None:
    """Write what the sandbox gets into ``dest``: the stripped notebook and the regular files
    beside it (read again without following links: the folder may have changed since)."""
    assert sub.notebook is not None
    dest.mkdir(parents=True, exist_ok=True)
    total = 0
    for rel, path in sorted(sub.files.items()):
        data = read_regular(path, MAX_FOLDER_BYTES - total, f"{sub.student_id}/{printable(rel)}")
        total += len(data)
        target = dest / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(data)
    (dest / f"{lesson}.ipynb").write_bytes(sub.stripped)


MAX_KEPT_OUTPUTS = 16 << 20
"""Outputs of a submission kept for the formgrader's view of it (the rest are named, not kept)."""


def outputs_of(sub: Submission) -> dict[str, list[Any]]:
    """The outputs the student's notebook showed, per code cell (by grade_id, else cell id),
    for the autograded notebook a TA reads. Read again, without links, and refused if the
    notebook changed since it was examined; at most MAX_KEPT_OUTPUTS bytes of them."""
    assert sub.notebook is not None
    data = read_regular(sub.notebook, MAX_NOTEBOOK_BYTES, "the notebook")
    if hashlib.sha256(data).hexdigest() != sub.digest:
        raise Refused("unreadable", "the notebook changed while it was being graded; grade again")
    out: dict[str, list[Any]] = {}
    kept = 0
    for cell in json.loads(data.decode("utf-8"))["cells"]:  # examined by parse_notebook already
        if cell.get("cell_type") != "code":
            continue
        meta = cell.get("metadata", {}).get("nbgrader", {})
        key = str(meta.get("grade_id") or cell.get("id"))
        shown = []
        for output in cell.get("outputs", []):
            size = len(json.dumps(output))
            if kept + size > MAX_KEPT_OUTPUTS:
                shown.append({"output_type": "stream", "name": "stdout",
                              "text": f"(an output of {size / (1 << 20):.0f} MiB, not kept by the grader)\n"})
                continue
            kept += size
            shown.append(output)
        out[key] = shown
    return out


# --------------------------------------------------------------------------- layouts

# Canvas "Download submissions": one folder of files <name>[_LATE]_<user id>_<submission id>_<file>;
# a file uploaded again keeps its name with -1, -2… before the extension.
_CANVAS = re.compile(r"^(?P<name>[A-Za-z0-9]+?)(?:_LATE)?_(?P<uid>\d+)_(?P<sid>\d+)_(?P<file>.+)$", re.I)
# Moodle "Download all submissions": a folder per student, <Full Name>_<participant id>_assignsubmission_file_
_MOODLE = re.compile(r"^(?P<name>.+)_(?P<pid>\d+)_assignsubmission_(?:file|onlinetext)_?$")
GRADESCOPE_METADATA = "submission_metadata.yml"


def _safe_id(text: str) -> str:
    """A name from an LMS as a usable student id (``Jane Doë`` → ``Jane_Doe``)."""
    ascii_text = unicodedata.normalize("NFKD", text).encode("ascii", "ignore").decode()
    return re.sub(r"[^A-Za-z0-9_.@+-]+", "_", ascii_text).strip("_.@+-") or "student"


def _canvas(root: Path, files: list[os.DirEntry], lesson: str) -> tuple[list[Submission], list[str]]:
    """Canvas's flat download: every student's files in one folder, named by the student."""
    groups: dict[tuple[str, str], dict[str, Path]] = {}
    ignored = []
    for entry in files:
        match = _CANVAS.match(entry.name)
        if not match:
            ignored.append(printable(entry.name))
            continue
        name = re.sub(r"-\d+(\.[^.]+)$", r"\1", match["file"])  # Canvas's -1 for an upload made again
        groups.setdefault((match["name"].lower(), match["uid"]), {})[name] = Path(entry.path)
    found = []
    for (name, uid), named in sorted(groups.items()):
        sub = Submission(display_id(f"{name}_{uid}"), root, lms_id=uid)
        try:
            if f"{lesson}.ipynb" not in named:
                raise Refused("missing_notebook", f"no {lesson}.ipynb among this student's files "
                                                  f"({', '.join(printable(n, 60) for n in sorted(named)[:5])})")
            sub.files = {n: p for n, p in named.items() if n != f"{lesson}.ipynb"}
            _read_notebook_into(sub, named[f"{lesson}.ipynb"], f"{lesson}.ipynb")
        except Refused as exc:
            sub.problem = (exc.status, exc.message)
        found.append(sub)
    return found, ignored


def _gradescope(root: Path, lesson: str) -> tuple[list[Submission], list[str]]:
    """Gradescope's export: a folder per submission and submission_metadata.yml naming who
    submitted each (``:submitters`` with ``:sid``, ``:email``, ``:name``); a group submission
    is graded once per submitter."""
    import yaml

    ignored: list[str] = []
    try:
        text = read_regular(root / GRADESCOPE_METADATA, 16 << 20, GRADESCOPE_METADATA).decode("utf-8")
        metadata = yaml.safe_load(text)
        if not isinstance(metadata, dict):
            raise ValueError("not a mapping")
    except (Refused, ValueError, UnicodeDecodeError, yaml.YAMLError) as exc:
        metadata = {}
        ignored.append(f"{GRADESCOPE_METADATA} (unreadable: {printable(exc, 80)}; folders named by submission)")
    found = []
    for folder in sorted(p for p in root.iterdir() if p.name != GRADESCOPE_METADATA):
        if folder.is_symlink() or not folder.is_dir() or folder.name.startswith("."):
            if folder.name not in (GRADESCOPE_METADATA,):
                ignored.append(printable(folder.name))
            continue
        entry = metadata.get(folder.name) if isinstance(metadata.get(folder.name), dict) else {}
        submitters = entry.get(":submitters") if isinstance(entry.get(":submitters"), list) else []
        people = [p for p in submitters if isinstance(p, dict)] or [{}]
        for person in people:
            lms = str(person.get(":sid") or person.get(":email") or "")
            sid = _safe_id(lms) if lms else _safe_id(str(person.get(":name") or folder.name))
            found.append(read_submission(folder, lesson, sid, lms_id=lms))
    return found, ignored


def find_submissions(root: Path, lesson: str, exclude: Path | None = None) -> tuple[list[Submission], list[str]]:
    """One :class:`Submission` per student in ``root``, and the (escaped) names of entries that
    are not submissions. ``exclude`` is OUT when it lies inside ``root``.

    Layouts: a folder per student named by the student id (``<id>/<lesson>.ipynb``, or
    nbgrader's ``<id>/<lesson>/<lesson>.ipynb``), and the downloads of Canvas (files
    ``<name>_<id>_<submission>_<file>``), Moodle (folders ``<name>_<id>_assignsubmission_file_``)
    and Gradescope (a folder per submission and ``submission_metadata.yml``). A link in place of
    a student folder is that student's ``link_refused``.
    """
    if (root / GRADESCOPE_METADATA).is_file() and not (root / GRADESCOPE_METADATA).is_symlink():
        return _gradescope(root, lesson)
    found: list[Submission] = []
    ignored: list[str] = []
    flat: list[os.DirEntry] = []
    with os.scandir(root) as entries:
        listing = sorted(entries, key=lambda e: e.name)
    for entry in listing:
        name = entry.name
        try:
            info = entry.stat(follow_symlinks=False)
        except OSError:
            ignored.append(printable(name))
            continue
        if name.startswith("."):  # .ipynb_checkpoints, .git
            ignored.append(printable(name))
            continue
        if stat.S_ISLNK(info.st_mode):
            sub = Submission(display_id(name), Path(entry.path))
            sub.problem = ("link_refused", f"{printable(name)} is a symbolic link, not a folder; links are not "
                                           "accepted in a submission")
            found.append(sub)
            continue
        if stat.S_ISREG(info.st_mode):
            flat.append(entry)
            continue
        if not stat.S_ISDIR(info.st_mode):
            ignored.append(printable(name))
            continue
        if exclude is not None and Path(entry.path).resolve() == exclude:
            continue
        moodle = _MOODLE.match(name)
        if moodle:
            found.append(read_submission(Path(entry.path), lesson, f"{_safe_id(moodle['name'])}_{moodle['pid']}",
                                         lms_id=moodle["pid"]))
        else:
            found.append(read_submission(Path(entry.path), lesson))
    canvas, skipped = _canvas(root, flat, lesson)
    return found + canvas, ignored + skipped


__all__ = [
    "MAX_FOLDER_BYTES",
    "MAX_FOLDER_FILES",
    "MAX_NOTEBOOK_BYTES",
    "Refused",
    "Submission",
    "display_id",
    "find_submissions",
    "is_valid_id",
    "outputs_of",
    "parse_notebook",
    "printable",
    "read_regular",
    "read_submission",
    "record_key",
    "snapshot",
    "strip_outputs",
]
