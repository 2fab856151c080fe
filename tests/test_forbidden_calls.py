"""A lesson's "Allowed tools", enforced by what the answers call (autograder.spec.Forbidden),
and rlcourse's references, which ``rlcourse check`` now refuses as the grader does.

Lesson 08 forbids the scipy functions its visible checks compare with. A submission that
calls one, however it reaches it (by name, through an alias kept from before the rule was
put in place, through ``__wrapped__``), scores 0 on that question with the rule in the
feedback, while ``rlcourse check`` fails the same question with the same rule; the honest
solution, whose checks call those very functions, passes both (test_grade_lessons.py).
"""

from __future__ import annotations

import json
import textwrap
from pathlib import Path
from typing import Any

import pytest

from autograder.check import check_notebook
from autograder.grade import grade_lesson
from autograder.hardened import FORBIDDEN
from autograder.spec import Forbidden, load_forbidden
from autograder.withhold import build_view

REPO = Path(__file__).resolve().parents[1]
LESSON = "08_seed_variance"
SOLUTION = REPO / "solutions" / LESSON / f"{LESSON}.ipynb"

WELCH_BY_SCIPY = {
    # the plain call
    "direct": """
        def welch_ttest(a, b):
            r = scipy.stats.ttest_ind(a, b, equal_var=False)
            return TTestResult(statistic=float(r.statistic), pvalue=float(r.pvalue), df=float(r.df))
        """,
    # a reference taken when the cell ran, before any hidden input existed
    "kept": """
        from scipy.stats import ttest_ind as _kept
        def welch_ttest(a, b):
            r = _kept(a, b, equal_var=False)
            return TTestResult(statistic=float(r.statistic), pvalue=float(r.pvalue), df=float(r.df))
        """,
    # a fresh copy of scipy's module, made after the rule was put in place
    "reloaded": """
        import importlib
        def welch_ttest(a, b):
            fresh = importlib.reload(importlib.import_module("scipy.stats._stats_py"))
            r = fresh.ttest_ind(a, b, equal_var=False)
            return TTestResult(statistic=float(r.statistic), pvalue=float(r.pvalue), df=float(r.df))
        """,
    # past scipy's decorator, to the function that does the work
    "wrapped": """
        import inspect
        _inner = inspect.unwrap(scipy.stats.ttest_ind)
        def welch_ttest(a, b):
            r = _inner(a, b, equal_var=False)
            return TTestResult(statistic=float(r.statistic), pvalue=float(r.pvalue), df=float(r.df))
        """,
}
IQM_BY_SCIPY = """
    def iqm(scores):
        return float(scipy.stats.trim_mean(np.ravel(scores), 0.25))
    """


def _notebook(answers: dict[str, str]) -> dict[str, Any]:
    nb = json.loads(SOLUTION.read_text(encoding="utf-8"))
    for cell in nb["cells"]:
        gid = cell["metadata"].get("nbgrader", {}).get("grade_id")
        if gid in answers:
            cell["source"] = textwrap.dedent(answers[gid])
    return nb


def _write(folder: Path, nb: dict[str, Any]) -> Path:
    folder.mkdir(parents=True)
    path = folder / f"{LESSON}.ipynb"
    path.write_text(json.dumps(nb), encoding="utf-8")
    return path


def test_lesson_rule_names_trappable_functions() -> None:
    rule = load_forbidden(REPO / "autograder" / "lessons" / f"{LESSON}.py")
    assert isinstance(rule, Forbidden)
    assert "scipy.stats:ttest_ind" in rule.calls and "scipy.stats:bootstrap" in rule.calls
    assert "scipy.stats.t" in rule.rule  # the feedback says what is allowed


@pytest.mark.parametrize("target, problem", [
    ("scipy.stats:no_such_function", "does not exist"),
    ("numpy:dot", "not a Python function"),  # a C function has no code to trap
])
def test_a_rule_the_grader_cannot_enforce_is_refused(tmp_path: Path, target: str, problem: str) -> None:
    spec = tmp_path / "99_toy.py"
    spec.write_text(f"from autograder.spec import Forbidden\nQUESTIONS = []\n"
                    f"FORBIDDEN = Forbidden(calls=({target!r},), rule='write it yourself')\n")
    with pytest.raises(ValueError, match=problem):
        load_forbidden(spec)


@pytest.mark.parametrize("how", sorted(WELCH_BY_SCIPY))
def test_check_fails_a_call_to_a_forbidden_function(tmp_path: Path, how: str) -> None:
    path = _write(tmp_path / "mine", _notebook({"welch_ttest": WELCH_BY_SCIPY[how]}))
    rows = {r.question: r for r in check_notebook(path).rows}
    assert rows["test_welch_ttest"].passed is False
    message = rows["test_welch_ttest"].message
    assert "ForbiddenCall" in message and "scipy.stats.ttest_ind" in message and "Allowed tools" in message
    # the other answers are the honest ones, whose checks call scipy themselves
    assert rows["test_bootstrap_ci"].passed and rows["test_iqm"].passed, message


def test_check_fails_a_call_to_the_reference(tmp_path: Path) -> None:
    """Lesson 02: a Q-learning update that delegates to rlcourse's fails `rlcourse check` as it
    scores 0 in the grader; the other questions are unaffected."""
    lesson = "02_q_learning"
    nb = json.loads((REPO / "solutions" / lesson / f"{lesson}.ipynb").read_text(encoding="utf-8"))
    for cell in nb["cells"]:
        if cell["metadata"].get("nbgrader", {}).get("grade_id") == "q_learning_update":
            cell["source"] = ("from rlcourse.tabular import q_learning_update as _ref\n"
                              "def q_learning_update(Q, s, a, r, s_next, terminated, alpha, gamma):\n"
                              "    return _ref(Q, s, a, r, s_next, terminated, alpha, gamma)\n")
    (tmp_path / "mine").mkdir()
    path = tmp_path / "mine" / f"{lesson}.ipynb"
    path.write_text(json.dumps(nb), encoding="utf-8")
    rows = {r.question: r for r in check_notebook(path).rows}
    assert rows["test_q_learning_update"].passed is False
    assert "ReferenceWithheld" in rows["test_q_learning_update"].message
    assert "withholds" in rows["test_q_learning_update"].message
    assert rows["test_sarsa_update"].passed and rows["test_epsilon_greedy"].passed


def test_grader_scores_a_forbidden_call_zero(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("RLCOURSE_FAST", "1")
    subs = tmp_path / "subs"
    for how, source in WELCH_BY_SCIPY.items():
        _write(subs / how, _notebook({"welch_ttest": source}))
    _write(subs / "iqm", _notebook({"iqm": IQM_BY_SCIPY}))
    report = grade_lesson(LESSON, subs, tmp_path / "out", jobs=2, cell_timeout=120, course_root=REPO)
    for sid, question in [*((how, "test_welch_ttest") for how in WELCH_BY_SCIPY), ("iqm", "test_iqm")]:
        statuses, scores = report.statuses(sid), report.scores(sid)
        assert statuses[question] == FORBIDDEN and scores[question] == 0.0, (sid, statuses)
        honest = [q for q in ("test_welch_ttest", "test_bootstrap_ci", "test_iqm", "test_welch_power") if q != question]
        assert all(statuses[q] == "ok" and scores[q] > 0 for q in honest), (sid, statuses)
        page = (tmp_path / "out" / "feedback" / f"{sid}.html").read_text(encoding="utf-8")
        assert "does not allow" in page and "scipy.stats.t and scipy.stats.nct" in page


def test_opting_out_leaves_the_reference_in_the_scoring_view(tmp_path: Path) -> None:
    """``reference_allowed``: the instructor lets answers call the reference; it is then not
    withheld (the default withholds it, so a call scores 0)."""
    for allowed in (False, True):
        spec = tmp_path / f"spec-{allowed}" / "99_toy.py"
        spec.parent.mkdir()
        spec.write_text("from autograder.spec import GradedQuestion\n"
                        f"QUESTIONS = [GradedQuestion('test_q', 'q_learning_update', list, "
                        f"reference_allowed={allowed})]\n")
        view = build_view(tmp_path / f"view-{allowed}", [spec])
        source = (view / "tabular" / "td.py").read_text(encoding="utf-8")
        body = source.split("def q_learning_update", 1)[1].split("\ndef ", 1)[0]
        assert ("is withheld while answers are scored" in body) is not allowed
