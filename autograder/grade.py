"""``rlcourse grade``: grade every submission of one lesson into an output folder.

Layout of ``OUT`` (``OUT/nbgrader`` is an ordinary nbgrader course directory)::

    OUT/grades.csv                  student_id,question,score,max_score,status
    OUT/totals.csv                  one row per student: each question, autograded, by_hand, total, max
    OUT/feedback/<student>.html     what the student gets back
    OUT/gradebook.db                nbgrader's SQLite gradebook (formgrader, nbgrader export)
    OUT/nbgrader_config.py          lets `nbgrader formgrader` / `nbgrader export` run in OUT
    OUT/nbgrader/solutions/<lesson>/   the instructor source graded against
    OUT/nbgrader/submitted|autograded|feedback/<student>/<lesson>/
    OUT/nbgrader/results/<student>.json   per-student outcome (the transaction record)
    OUT/nbgrader/logs/              nbgrader and kernel logs
    OUT/submissions/                a zip given as SUBMISSIONS, extracted (autograder.archive)

Grading is a transaction per student: the record is removed before a student is graded and
written (atomically) after, together with the feedback page. A rerun with the same ``OUT``
skips students whose submission and lesson source are unchanged and whose record is final,
regrades the rest, and rebuilds grades.csv, totals.csv and every feedback page from the
gradebook, so scores and comments entered by hand in the formgrader show up
(:func:`refresh_feedback` does only that, for ``rlcourse feedback``).
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import shutil
import sys
import tempfile
import traceback
import warnings
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from queue import Queue
from typing import Any

from tqdm import tqdm

from autograder._nbgrader import create_gradebook, make_api, nbgrader_error, submission_record
from autograder.archive import EXTRACT_DIR, check_archive, extract_submissions, is_zip
from autograder.config import (
    CONFIG_FILE,
    COURSE_ID,
    DEFAULT_CELL_TIMEOUT,
    DEFAULT_STUDENT_TIMEOUT,
    SOURCE_DIR,
    default_course_root,
)
from autograder.course import (
    Question,
    SourceError,
    UsageError,
    copy_lesson_source,
    lesson_questions,
    locate_source_problem,
    resolve_lessons,
    tree_digest,
    write_atomic,
)
from autograder.feedback import summary_page
from autograder.intake import (
    Refused,
    Submission,
    find_submissions,
    is_valid_id,
    outputs_of,
    printable,
    record_key,
    snapshot,
)
from autograder.report import Report, render
from autograder.runner import DEFAULT_RUNNER, SANDBOX_RUNNER, StudentJob, StudentOutcome
from autograder.sandbox import SANDBOX_MODES, build_font_cache, bwrap_works
from autograder.spec import DEFAULT_SECRET, SECRET_ENV, SECRET_FILE, all_specs, course_secret, find_spec
from autograder.withhold import build_view
from autograder.workers import GradingWorker, RayGradingWorker, ensure_ray

BACKENDS = ("local", "ray")

GRADES_COLUMNS = ("student_id", "question", "score", "max_score", "status")
NBGRADER_DIR = "nbgrader"
STATE_FILE = "rlcourse-state.json"
VIEW_DIR = "scoring-view"
# Per-student outcomes that mean "no score could be computed": every question scores 0.
FAILED = ("missing_notebook", "malformed_notebook", "invalid_student_id", "link_refused", "unsupported_file",
          "too_large", "unreadable", "timeout", "error")


@dataclass
class StudentResult:
    """The persisted outcome of grading one student (``OUT/nbgrader/results/<id>.json``)."""

    student_id: str
    status: str
    """``graded`` or one of :data:`FAILED`."""
    message: str = ""
    submission_sha256: str = ""
    source_sha256: str = ""
    timed_out_cells: list[str] = field(default_factory=list)
    seconds: float = 0.0
    """Wall time the grading worker spent on this student (0 when nothing ran)."""
    statuses: dict[str, str] = field(default_factory=dict)
    """Per-question statuses from the runner, overriding the gradebook-derived ones."""
    report: dict[str, Any] | None = None
    """The feedback as data (autograder.report), for the hardened runner's students."""
    lms_id: str = ""
    """The id an LMS download gave the student (autograder.intake.Submission.lms_id)."""


@dataclass
class GradeReport:
    lesson: str
    out_dir: Path
    questions: list[Question]
    results: dict[str, StudentResult]
    """Every student found in SUBMISSIONS, by id."""
    rows: list[dict[str, Any]]
    """The rows of grades.csv (``score``/``max_score`` as floats)."""
    skipped: list[str] = field(default_factory=list)
    """Students not regraded because nothing changed since the last run."""
    ignored: list[str] = field(default_factory=list)
    """Entries of SUBMISSIONS that are not student folders (loose files, hidden folders),
    their names escaped (autograder.intake.printable)."""

    def scores(self, student_id: str) -> dict[str, float]:
        return {r["question"]: r["score"] for r in self.rows if r["student_id"] == student_id}

    def statuses(self, student_id: str) -> dict[str, str]:
        return {r["question"]: r["status"] for r in self.rows if r["student_id"] == student_id}


# --------------------------------------------------------------------------- helpers


def _rmtree(path: Path) -> None:
    # nbgrader makes autograded files read-only (0444); rmtree copes as we own the folders.
    if path.exists():
        shutil.rmtree(path)


@contextmanager
def _gradebook(db_path: Path) -> Iterator[Any]:
    from nbgrader.api import Gradebook

    with Gradebook(f"sqlite:///{db_path.resolve()}", COURSE_ID) as gb:
        yield gb


def _fmt(x: float) -> str:
    return f"{x:g}"


# --------------------------------------------------------------------------- course set-up


def _prepare_course(course_root: Path, lesson: str, out: Path, force: bool) -> tuple[Path, str]:
    """Create (or reuse) OUT's nbgrader course for ``lesson``.

    Returns the course directory and the digest of the lesson source it grades against.
    """
    nb_root = out / NBGRADER_DIR
    db_path = out / "gradebook.db"
    state_file = nb_root / STATE_FILE
    with tempfile.TemporaryDirectory(prefix="rlcourse-grade-") as tmp:
        staged = Path(tmp) / lesson
        copy_lesson_source(course_root, lesson, staged)
        digest = tree_digest(staged)
        state = json.loads(state_file.read_text()) if state_file.is_file() else None
        if state is not None:
            if state.get("lesson") != lesson:
                raise UsageError(
                    f"{out} holds grades for lesson {state.get('lesson')!r}; "
                    f"use another --out for {lesson!r}"
                )
            if state.get("source_sha256") == digest:
                return nb_root, digest
            if not force:
                raise UsageError(
                    f"{SOURCE_DIR}/{lesson} changed since {out} was graded; use a new --out, "
                    "or --force to regrade from scratch (discards manual grades stored there)"
                )
        elif db_path.exists() and not nb_root.exists():
            raise UsageError(f"{db_path} was not created by `rlcourse grade`; use another --out")
        # Fresh start: no state, an interrupted set-up, or --force after a source change.
        _rmtree(nb_root)
        db_path.unlink(missing_ok=True)
        _rmtree(out / "feedback")
        (out / "grades.csv").unlink(missing_ok=True)
        shutil.copytree(staged, nb_root / SOURCE_DIR / lesson)
    create_gradebook(db_path)
    api = make_api(nb_root, db_path)
    result = api.generate_assignment(lesson, force=True, create=True)
    if not result["success"]:
        reason = nbgrader_error(result)
        where = locate_source_problem(nb_root / SOURCE_DIR / lesson / f"{lesson}.ipynb", reason)
        raise SourceError(f"nbgrader refused {SOURCE_DIR}/{lesson}/{lesson}.ipynb: {reason}{where}")
    _write_nbgrader_config(out)
    write_atomic(state_file, json.dumps({"lesson": lesson, "source_sha256": digest}))
    return nb_root, digest


def _write_nbgrader_config(out: Path) -> None:
    write_atomic(
        out / "nbgrader_config.py",
        "# Written by `rlcourse grade`: run `nbgrader formgrader` or `nbgrader export` here.\n"
        "import os\n\n"
        "import autograder\n\n"
        "c = get_config()  # noqa: F821\n"
        "# the course's settings, from the rlcourse installed where this runs (no path of the grading machine)\n"
        f"load_subconfig(os.path.join(os.path.dirname(autograder.__file__), {CONFIG_FILE.name!r}))  # noqa: F821\n"
        "_here = os.path.dirname(os.path.abspath(__file__))\n"
        f"c.CourseDirectory.root = os.path.join(_here, {NBGRADER_DIR!r})\n"
        "c.CourseDirectory.db_url = 'sqlite:///' + os.path.join(_here, 'gradebook.db')\n"
        "# nbgrader export writes grades.csv by default, which would replace ours.\n"
        "c.ExportPlugin.to = os.path.join(_here, 'nbgrader_export.csv')\n",
    )


# --------------------------------------------------------------------------- results


def _result_path(nb_root: Path, student_id: str) -> Path:
    return nb_root / "results" / f"{record_key(student_id)}.json"


def _feedback_path(out: Path, student_id: str) -> Path:
    return out / "feedback" / f"{record_key(student_id)}.html"


def _load_result(nb_root: Path, student_id: str) -> StudentResult | None:
    path = _result_path(nb_root, student_id)
    try:
        return StudentResult(**json.loads(path.read_text(encoding="utf-8")))
    except (OSError, ValueError, TypeError):
        return None


def _zero_grades(gb: Any, lesson: str, student_id: str) -> None:
    """Record a submission that could not be graded as all zeros, as nbgrader does for a
    missing notebook, so `nbgrader export` agrees with grades.csv."""
    submission = submission_record(gb, lesson, student_id)
    for notebook in submission.notebooks:
        for grade in notebook.grades:
            grade.auto_score = 0.0
            grade.manual_score = None
            grade.extra_credit = None
            grade.needs_manual_grade = False
    gb.db.commit()


def _question_status(
    question: Question, grade: Any, timed_out: list[str], statuses: dict[str, str] | None = None
) -> tuple[float, str]:
    score = float(grade.score or 0.0)
    if grade.manual_score is not None:  # entered in the formgrader: it decides
        return score, "graded_by_hand"
    if statuses and question.kind == "autograded" and question.grade_id in statuses:
        return score, statuses[question.grade_id]
    if question.grade_id in timed_out:
        return score, "timeout"
    if grade.needs_manual_grade:
        return score, "needs_manual_grading"
    if question.kind == "manual" and grade.manual_score is None and grade.auto_score == 0:
        return score, "no_response"  # nbgrader: the answer cell was left unchanged
    if score >= question.max_score:
        return score, "ok"
    return score, ("partial" if score > 0 else "failed")


def _with_gradebook(report: Report, grades: dict[str, Any], comments: dict[str, str]) -> Report:
    """``report`` with what was entered by hand in the formgrader: scores and comments."""
    for q in report.questions:
        grade = grades.get(q.grade_id)
        if grade is not None and grade.manual_score is not None:
            before = q.score
            q.score, q.status = float(grade.score or 0.0), "graded_by_hand"
            if q.kind == "autograded" and before != q.score:
                q.details.insert(0, f"the autograder gave {before or 0:g} points; changed by hand to {q.score:g}")
            elif q.kind == "manual":
                q.cause = "graded by hand"
        comment = comments.get(q.grade_id) or (comments.get(q.answer_cell) if q.answer_cell else None)
        if comment:
            q.comment = printable(comment, 4000, keep_newlines=True)
    return report


def _finalize(out: Path, db_path: Path, lesson: str, questions: list[Question],
              results: dict[str, StudentResult]) -> list[dict[str, Any]]:
    """The rows of grades.csv from the gradebook, and every feedback page rendered again with
    what the gradebook holds now (manual scores and comments from the formgrader)."""
    rows: list[dict[str, Any]] = []
    with _gradebook(db_path) as gb:
        for sid in sorted(results):
            result = results[sid]
            grades: dict[str, Any] = {}
            comments: dict[str, str] = {}
            if result.status == "graded":
                try:
                    notebook = gb.find_submission_notebook(lesson, lesson, sid)
                    grades = {g.name: g for g in notebook.grades}
                    comments = {c.name: c.manual_comment for c in notebook.comments if c.manual_comment}
                except Exception:  # MissingEntry: the record says graded, the gradebook not
                    result = StudentResult(sid, "error", "no grades in the gradebook")
            for q in questions:
                if result.status == "graded" and q.grade_id in grades:
                    score, status = _question_status(
                        q, grades[q.grade_id], result.timed_out_cells, result.statuses
                    )
                else:
                    score, status = 0.0, result.status if result.status != "graded" else "error"
                rows.append(
                    {
                        "student_id": sid,
                        "question": q.grade_id,
                        "score": score,
                        "max_score": q.max_score,
                        "status": status,
                    }
                )
            if result.status == "graded" and result.report and grades:
                page = render(_with_gradebook(Report.from_dict(result.report), grades, comments))
                write_atomic(_feedback_path(out, sid), page)
    return rows


def _rows(
    db_path: Path, lesson: str, questions: list[Question], results: dict[str, StudentResult]
) -> list[dict[str, Any]]:
    """grades.csv's rows (no page written): for one student's page before the end of a run."""
    with tempfile.TemporaryDirectory() as scratch:
        bare = {sid: StudentResult(**{**asdict(r), "report": None}) for sid, r in results.items()}
        return _finalize(Path(scratch), db_path, lesson, questions, bare)


def _write_totals_csv(path: Path, rows: list[dict[str, Any]], questions: list[Question],
                      results: dict[str, StudentResult]) -> None:
    """One row per student, for a gradebook import: the LMS's id for the student when the
    submissions came from an LMS download, each question's points, the autograded and by-hand
    totals, the total and the maximum (docs/instructors.md maps the columns per LMS)."""
    kinds = {q.grade_id: q.kind for q in questions}
    maximum = sum(q.max_score for q in questions)
    by_student: dict[str, dict[str, float]] = {}
    for r in rows:
        by_student.setdefault(r["student_id"], {})[r["question"]] = r["score"]
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["student_id", "lms_id", *[q.grade_id for q in questions], "autograded", "by_hand", "total",
                     "max"])
    for sid, scores in by_student.items():
        auto = sum(v for g, v in scores.items() if kinds.get(g) == "autograded")
        manual = sum(v for g, v in scores.items() if kinds.get(g) == "manual")
        lms = results[sid].lms_id if sid in results else ""
        writer.writerow([sid, lms, *[_fmt(scores.get(q.grade_id, 0.0)) for q in questions], _fmt(auto), _fmt(manual),
                         _fmt(auto + manual), _fmt(maximum)])
    write_atomic(path, buf.getvalue())


def _write_grades_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(GRADES_COLUMNS)
    for r in rows:
        writer.writerow(
            [r["student_id"], r["question"], _fmt(r["score"]), _fmt(r["max_score"]), r["status"]]
        )
    write_atomic(path, buf.getvalue())


# --------------------------------------------------------------------------- main entry


def grade_lesson(
    lesson: str,
    submissions_dir: Path | str,
    out_dir: Path | str,
    *,
    jobs: int = 1,
    cell_timeout: int = DEFAULT_CELL_TIMEOUT,
    student_timeout: float = DEFAULT_STUDENT_TIMEOUT,
    course_root: Path | str | None = None,
    force: bool = False,
    progress: bool = False,
    runner: str = "auto",
    sandbox: str = "auto",
    backend: str = "local",
) -> GradeReport:
    """Grade every student folder in ``submissions_dir`` against ``solutions/<lesson>``.

    Writes ``out_dir/grades.csv``, ``out_dir/feedback/<student>.html`` and the gradebook
    ``out_dir/gradebook.db``. Submissions that cannot be graded get status rows with score
    0; they never stop the others. ``force`` regrades students whose submission did not
    change (and allows a changed lesson source, starting ``out_dir`` afresh).

    ``runner="auto"`` grades with the hardened :class:`autograder.hardened.SandboxRunner`
    when the lesson has a grading spec (autograder/lessons/<lesson>.py, or
    ``<course_root>/grading/<lesson>.py``), else with plain nbgrader and a warning.
    ``sandbox``: ``auto`` (bubblewrap when available), ``bwrap`` or ``none``.
    ``backend``: ``local`` (worker processes here) or ``ray`` (the same workers as Ray
    actors, on the cluster named by ``RAY_ADDRESS`` or a local Ray; see
    :class:`autograder.workers.RayGradingWorker` for what a cluster needs).
    ``submissions_dir`` may also be a zip file (autograder.archive): it is extracted safely
    into ``out_dir/submissions`` first.

    Raises UsageError for an unknown lesson or a missing submissions folder, SourceError
    when nbgrader refuses the lesson's source notebook.
    """
    root = Path(course_root) if course_root is not None else default_course_root()
    (lesson,) = resolve_lessons(root, lesson)
    submissions = Path(submissions_dir)
    if jobs < 1:
        raise UsageError("--jobs must be at least 1")
    if backend not in BACKENDS:
        raise UsageError(f"unknown backend {backend!r} (choose one of: {', '.join(BACKENDS)})")
    if backend == "ray":
        try:
            ensure_ray()
        except RuntimeError as exc:
            raise UsageError(str(exc)) from None
    if sandbox not in SANDBOX_MODES:
        raise UsageError(f"unknown sandbox {sandbox!r} (choose one of: {', '.join(SANDBOX_MODES)})")
    out = Path(out_dir).resolve()
    archive = submissions if is_zip(submissions) else None
    if archive is not None:
        check_archive(archive)  # refuse an unsafe zip before OUT is touched
        submissions = out / EXTRACT_DIR  # extracted below, once OUT is known to be ours
    elif submissions.is_file():
        raise UsageError(f"SUBMISSIONS must be a folder or a zip file: {submissions}")
    elif not submissions.is_dir():
        raise UsageError(f"submissions folder not found: {submissions}")
    if submissions.resolve().is_relative_to(out / NBGRADER_DIR):
        # grading rebuilds OUT/nbgrader/submitted/: it would delete what it is reading
        raise UsageError(f"SUBMISSIONS must not lie inside {out / NBGRADER_DIR}")
    out.mkdir(parents=True, exist_ok=True)

    spec_path = find_spec(lesson, root)
    if runner == "auto":
        runner = SANDBOX_RUNNER if spec_path is not None else DEFAULT_RUNNER
        if spec_path is None:
            warnings.warn(
                f"no grading spec for {lesson}: grading with plain nbgrader, whose hidden tests "
                "run in the student's kernel (not hardened against cheating)",
                stacklevel=2,
            )
    if sandbox == "bwrap" and runner == SANDBOX_RUNNER and not bwrap_works():
        raise UsageError("--sandbox bwrap: bubblewrap (bwrap) is not installed or cannot create namespaces here")
    secret, _ = course_secret(root)
    if spec_path is not None:
        # a changed spec or secret changes the hidden cases
        source_digest_extra = hashlib.sha256(spec_path.read_bytes() + b"\0" + secret.encode()).hexdigest()
        if secret == DEFAULT_SECRET:
            warnings.warn(f"grading with the public default secret: anyone with the repository can compute "
                          f"these hidden inputs. For a class, set ${SECRET_ENV} or write a secret of your own "
                          f"into {root / SECRET_FILE}", stacklevel=2)
    else:
        source_digest_extra = ""
    nb_root, source_digest = _prepare_course(root, lesson, out, force)
    if archive is not None:
        submissions = extract_submissions(archive, out, lesson)
    if source_digest_extra:  # a changed spec regrades everyone (the records are not reused)
        source_digest = hashlib.sha256((source_digest + source_digest_extra + runner).encode()).hexdigest()
    db_path = out / "gradebook.db"
    questions = lesson_questions(nb_root / SOURCE_DIR / lesson / f"{lesson}.ipynb")
    (nb_root / "logs").mkdir(exist_ok=True)

    view_dir = ""
    if runner == SANDBOX_RUNNER:  # the rlcourse that student code sees while it is scored
        view_dir = str(build_view(nb_root / VIEW_DIR, list(all_specs(root).values())).parent)
        build_font_cache(nb_root / VIEW_DIR / "fonts")

    results: dict[str, StudentResult] = {}
    skipped: list[str] = []
    todo: list[Submission] = []
    failed_now: list[StudentResult] = []
    submitted, ignored = find_submissions(submissions, lesson, exclude=out)
    if not submitted:
        shown = f"; ignored: {', '.join(ignored[:10])}" if ignored else ""
        raise UsageError(f"no submissions in {submissions}: expected a folder per student (named by the student "
                         f"id, holding {lesson}.ipynb) or a Canvas, Moodle or Gradescope download{shown}")
    for sub in submitted:
        try:  # one student's folder, however odd, is that student's problem only
            previous = _load_result(nb_root, sub.student_id)
            if (
                not force
                and previous is not None
                and previous.status != "error"  # errors may be transient: always retried
                and previous.submission_sha256 == sub.digest
                and previous.source_sha256 == source_digest
                and _feedback_path(out, sub.student_id).is_file()
            ):
                results[sub.student_id] = previous
                skipped.append(sub.student_id)
                continue
            # Start of this student's transaction: no record until it is complete again.
            _result_path(nb_root, sub.student_id).unlink(missing_ok=True)
            if sub.problem is not None:
                status, message = sub.problem
                failed_now.append(StudentResult(sub.student_id, status, message, sub.digest, source_digest,
                                                lms_id=sub.lms_id))
            else:
                todo.append(sub)
        except Exception as exc:
            failed_now.append(StudentResult(sub.student_id, "error", _grader_error(exc, nb_root), lms_id=sub.lms_id))

    bar = tqdm(
        total=len(skipped) + len(failed_now) + len(todo),
        desc=f"grading {lesson}",
        unit="student",
        disable=not progress,
        file=sys.stderr,
    )
    bar.update(len(skipped))

    def record(result: StudentResult, nbgrader_html: str | None) -> None:
        sid = result.student_id
        feedback = _feedback_path(out, sid)
        if result.status in FAILED:
            if is_valid_id(sid):
                with _gradebook(db_path) as gb:
                    _zero_grades(gb, lesson, sid)
                for step in ("autograded", "feedback", "submitted"):
                    _rmtree(nb_root / step / sid)
            rows = [
                {"question": q.grade_id, "score": 0.0, "max_score": q.max_score} for q in questions
            ]
            page = summary_page(
                lesson,
                sid,
                f"Your submission could not be graded ({result.status}).",
                result.message,
                rows,
            )
            write_atomic(feedback, page)
        elif result.report is not None:
            write_atomic(feedback, render(Report.from_dict(result.report)))
        elif nbgrader_html is not None:
            write_atomic(feedback, Path(nbgrader_html).read_bytes())
        else:
            fb_rows = _rows(db_path, lesson, questions, {sid: result})
            page = summary_page(lesson, sid, "Your submission was graded.", result.message, fb_rows)
            write_atomic(feedback, page)
        # The record is written last: it is what makes the student count as done.
        write_atomic(_result_path(nb_root, sid), json.dumps(asdict(result), indent=1))

    def finish(result: StudentResult, nbgrader_html: str | None) -> None:
        result.message = printable(result.message, 2000)
        try:
            record(result, nbgrader_html)
        except Exception as exc:  # e.g. a disk full: this student stays ungraded, the rest go on
            result = StudentResult(result.student_id, "error", _grader_error(exc, nb_root), lms_id=result.lms_id)
        results[result.student_id] = result
        bar.update(1)

    try:
        for result in failed_now:
            finish(result, None)
        if todo:
            _grade_in_workers(
                todo,
                lesson,
                nb_root,
                db_path,
                source_digest,
                jobs,
                cell_timeout,
                student_timeout,
                runner,
                finish,
                sandbox,
                str(spec_path or ""),
                backend,
                view_dir,
                secret,
            )
    finally:
        bar.close()

    rows = _finalize(out, db_path, lesson, questions, results)
    _write_grades_csv(out / "grades.csv", rows)
    _write_totals_csv(out / "totals.csv", rows, questions, results)
    return GradeReport(lesson, out, questions, results, rows, skipped, ignored)


def refresh_feedback(lesson: str, out_dir: Path | str) -> GradeReport:
    """Rebuild grades.csv, totals.csv and the feedback pages of ``out_dir`` from its records and
    its gradebook, grading nothing: the step after grading written answers in the formgrader."""
    out = Path(out_dir).resolve()
    nb_root = out / NBGRADER_DIR
    state_file = nb_root / STATE_FILE
    if not state_file.is_file():
        raise UsageError(f"{out} holds no grades from `rlcourse grade` (no {NBGRADER_DIR}/{STATE_FILE})")
    graded = json.loads(state_file.read_text()).get("lesson")
    if graded != lesson:
        raise UsageError(f"{out} holds grades for lesson {graded!r}, not {lesson!r}")
    questions = lesson_questions(nb_root / SOURCE_DIR / lesson / f"{lesson}.ipynb")
    results: dict[str, StudentResult] = {}
    for path in sorted((nb_root / "results").glob("*.json")):
        try:
            result = StudentResult(**json.loads(path.read_text(encoding="utf-8")))
        except (OSError, ValueError, TypeError):
            continue
        results[result.student_id] = result
    rows = _finalize(out, out / "gradebook.db", lesson, questions, results)
    _write_grades_csv(out / "grades.csv", rows)
    _write_totals_csv(out / "totals.csv", rows, questions, results)
    return GradeReport(lesson, out, questions, results, rows)


def _grader_error(exc: BaseException, nb_root: Path) -> str:
    """A bug or an OS error of the grader itself, met while handling one student: logged with
    its traceback, reported in one line (such a student is retried on the next run)."""
    with (nb_root / "logs" / "grader-errors.log").open("a", encoding="utf-8") as log:
        log.write("".join(traceback.format_exception(exc)) + "\n")
    return printable(f"grader error: {type(exc).__name__}: {exc} (see logs/grader-errors.log)", 300)


def _grade_in_workers(
    todo: list[Submission],
    lesson: str,
    nb_root: Path,
    db_path: Path,
    source_digest: str,
    jobs: int,
    cell_timeout: int,
    student_timeout: float,
    runner: str,
    finish: Any,
    sandbox: str = "auto",
    spec_path: str = "",
    backend: str = "local",
    view_dir: str = "",
    secret: str = "",
) -> None:
    n_workers = min(jobs, len(todo))
    worker_cls = RayGradingWorker if backend == "ray" else GradingWorker
    workers: Queue[GradingWorker | RayGradingWorker] = Queue()
    all_workers = [worker_cls(runner, nb_root / "logs" / f"worker-{i}.log") for i in range(n_workers)]
    for worker in all_workers:
        worker.start()  # start them all now: the imports overlap
        workers.put(worker)

    def grade_one(sub: Submission) -> tuple[Submission, StudentOutcome]:
        try:
            # nbgrader's submitted/<student>/<lesson>/ layout, rebuilt from scratch, is the
            # snapshot the sandbox gets: regular files, the notebook without its outputs.
            submitted = nb_root / "submitted" / sub.student_id / lesson
            _rmtree(submitted.parent)
            snapshot(sub, submitted, lesson)
            outputs = nb_root / "outputs" / f"{sub.key}.json"  # what the student saw, for the TA
            write_atomic(outputs, json.dumps(outputs_of(sub), ensure_ascii=False))
        except Refused as exc:
            return sub, StudentOutcome(exc.status, exc.message)  # type: ignore[arg-type]
        except Exception as exc:  # one unreadable submission must not stop the others
            return sub, StudentOutcome("error", _grader_error(exc, nb_root))
        job = StudentJob(
            lesson=lesson,
            student_id=sub.student_id,
            course_root=str(nb_root),
            db_path=str(db_path),
            cell_timeout=cell_timeout,
            log_path=str(nb_root / "logs" / f"{sub.student_id}.log"),
            files_dir=str(submitted),
            sandbox=sandbox,
            student_timeout=student_timeout,
            spec_path=spec_path,
            view_dir=view_dir,
            outputs_path=str(outputs),
            secret=secret,
        )
        worker = workers.get()
        try:
            return sub, worker.run(job, student_timeout)
        except Exception as exc:
            return sub, StudentOutcome("error", _grader_error(exc, nb_root))
        finally:
            workers.put(worker)

    pool = ThreadPoolExecutor(max_workers=n_workers, thread_name_prefix="grade")
    try:
        futures = [pool.submit(grade_one, sub) for sub in todo]
        for future in as_completed(futures):
            sub, outcome = future.result()
            result = StudentResult(
                sub.student_id,
                outcome.status,
                outcome.message,
                sub.digest,
                source_digest,
                list(outcome.timed_out_cells),
                outcome.seconds,
                dict(outcome.statuses),
                outcome.report,
                sub.lms_id,
            )
            finish(result, outcome.feedback_html)
    except BaseException:
        # Ctrl-C or a bug here: stop the workers first so the pool's threads return at once.
        for worker in all_workers:
            worker.kill()
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    finally:
        pool.shutdown(wait=True)
        for worker in all_workers:
            worker.close()
