"""Grading specs: the instructor's hidden cases per question, and trusted comparisons.

A lesson's spec is a Python file ``autograder/lessons/<lesson>.py`` (or
``<course root>/grading/<lesson>.py`` for a course kept elsewhere), never copied into a
release or the sandbox. It defines ``QUESTIONS``, a list of :class:`GradedQuestion`: for
the test cell ``grade_id``, the student function to call, and a function returning the
hidden :class:`Case` list. Each case carries its own ``check(case, output)``, run here in
the grader with the reference implementation, on values decoded by :func:`decode` (which
only ever yields exact ndarrays, ints, floats, bools, strings, None and lists). A lesson
whose rules forbid library functions in its answers also defines ``FORBIDDEN``, a
:class:`Forbidden`.
"""

from __future__ import annotations

import base64
import builtins
import copy
import hashlib
import importlib.util
import inspect
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from autograder.harness import FORBIDDEN_ERROR, STATISTICS, statistic_function, trap_points

SPEC_DIR = Path(__file__).with_name("lessons")
_DTYPES = {"<f8": np.float64, "<i8": np.int64, "|b1": np.bool_}
_TENSOR_NAMES = ("float16", "float32", "float64", "int8", "int16", "int32", "int64", "uint8", "bool")


class Mismatch(Exception):
    """A student's output failed a check; the message is shown to the student."""


class Rejected:
    """A value the harness refused to encode (a custom class, an ndarray subclass, ...)."""

    def __init__(self, what: str) -> None:
        self.what = what

    def __repr__(self) -> str:
        return f"<{self.what}>"


# What the harness says of a value it would not encode (never the value's own type name).
_REJECTED = {"array": "an array of an unsupported dtype or size", "object": "an object of another type"}

# Exception names shown in feedback; any other is the student's own class, named by them.
KNOWN_ERRORS = frozenset(
    name for name, obj in vars(builtins).items() if isinstance(obj, type) and issubclass(obj, BaseException)
) | {"LinAlgError", "AxisError", "ReferenceWithheld", "CheckFailed", FORBIDDEN_ERROR}


def shown_error(name: object) -> str:
    """An exception type name as feedback may show it."""
    text = str(name)
    return text if text in KNOWN_ERRORS else "an exception of a class defined in the notebook"


def shown_shape(got: tuple[int, ...], expected: tuple[int, ...]) -> str:
    """``got`` as feedback may show it: quoted when made of the expected dimensions (and 1),
    as the usual mistakes are ((B,) for (B, 1), a transposed matrix); else in words."""
    allowed = set(expected) | {0, 1}
    if len(got) <= len(expected) + 1 and all(d in allowed for d in got):
        return f"shape {got}"
    return "another shape"


@dataclass(frozen=True)
class TensorValue:
    """A torch tensor the student's function returned (or a gradient), decoded: its values as
    an exact float64/int64/bool ndarray, its dtype's name and whether it requires grad."""

    array: np.ndarray
    dtype: str
    requires_grad: bool


@dataclass
class Output:
    """What one hidden case produced, decoded. ``error`` is the exception type, if any, and
    ``where`` the notebook cell and line it came from; ``grads`` the gradients the case asked
    for (``Case.grads``), None where none flowed."""

    returns: list[Any]
    after: list[Any]
    error: str | None
    where: tuple[str, int] | None = None
    grads: list[Any] = field(default_factory=list)
    attributes: list[Any] = field(default_factory=list)


@dataclass(frozen=True)
class ModuleValue:
    """A :class:`Module` argument after the call: its parameters, decoded (TensorValue), and for
    each whether it is still the Parameter object the module was built with."""

    parameters: list[Any]
    kept: list[bool]


@dataclass
class Case:
    label: str
    """Said in the feedback when the case fails (the kind of input, never its values)."""
    args: tuple[Any, ...]
    check: Callable[[Case, Output], None]
    """Raises :class:`Mismatch` when the output is wrong."""
    kwargs: dict[str, Any] = field(default_factory=dict)
    repeat: int = 1
    report: tuple[int, ...] = ()
    """Indices of arguments whose value after the call is sent back (in-place semantics)."""
    grads: tuple[int, ...] = ()
    """Indices of :class:`Tensor` arguments (``requires_grad=True``) whose gradient of the sum
    of the first result is sent back."""
    grads_of: tuple[int, ...] = ()
    """When the function returns a tuple: the positions in it whose gradients are sent
    (``Output.grads`` then holds, part by part, one gradient per index of ``grads``)."""
    attributes: tuple[str, ...] = ()
    """Attributes of the first result sent back in ``Output.attributes`` (for a function that
    returns a result object, which cannot cross itself)."""


@dataclass
class Example:
    """A visible case, shown to the student by ``check(name)``: the function on ``args`` must
    return ``expected`` (a number, or an array of that shape) within ``atol``. When it does not,
    the message gives the hint of the first of ``mistakes`` (hint → a function making that
    mistake) whose result the answer matches, else ``hint``. Work ``expected`` out by hand and
    say how in a comment: the visible cases are the student's worked examples."""

    args: tuple[Any, ...]
    expected: Any
    hint: str = ""
    mistakes: dict[str, Callable[..., Any]] = field(default_factory=dict)
    atol: float = 1e-8


@dataclass
class GradedQuestion:
    grade_id: str
    function: str
    cases: Callable[[np.random.Generator], list[Case]]
    """The hidden cases, drawn from the generator it is given (:func:`hidden_rng`: seeded by
    the course secret, the lesson and the question), so that the public repository does not
    tell which inputs a class is graded on. Fixed edge cases may be listed as they are."""
    final: Callable[[list[Case], list[Output]], None] | None = None
    """Optional check across all cases (e.g. "the same seed gives the same actions")."""
    hint: str = ""
    reference: str = ""
    """The rlcourse function a submission must not call (default: ``function``). Set it when
    rlcourse computes the answer under another name (lesson 04's ``sample_batch`` is
    ``ReplayBuffer``'s sampling)."""

    helpers: tuple[str, ...] = ()
    """Earlier graded functions this one may call, as ``"name=module:attr"`` (or
    ``"module:name"``) naming the rlcourse reference: while it runs on the hidden inputs,
    ``name`` in the notebook points to that reference (autograder.withhold.standin), so one
    wrong helper costs only its own question (e.g. value iteration graded with a correct
    Bellman backup). Only functions of earlier questions: a stand-in must never be reachable
    before its own question is scored."""

    visible: Callable[[Callable[..., Any]], None] | Sequence[Example] | None = None
    """What the notebook's ``check(name)`` runs (autograder.visible): a list of :class:`Example`,
    or a function of the student's function that raises ``rlcourse.checks.CheckFailed`` with a
    hint, for what values cannot show (a type, an input changed in place, a gradient, a sampler's
    statistics). Such a function that also runs worked examples names them in its ``examples``
    attribute (the list, or a function returning it), so that their mistakes are tested as a
    list's are (tests/_lesson_checks.py)."""

    withhold: tuple[str, ...] = ()
    """rlcourse functions (``module:qualname``) that compute this answer under another name,
    withheld while answers are scored besides the reference (autograder.withhold)."""

    partial: bool = False
    """Per-case partial credit: the points times the share of hidden cases passed (status
    ``partial``). Off by default: a function right on some inputs only is usually wrong."""

    reference_allowed: bool = False
    """The instructor's opt-out: answers may call this question's reference. By default the
    reference is withheld while answers are scored (autograder.withhold), so an answer that
    calls it scores 0 (``flagged_reference``). Opting out leaves it in the scoring view, where
    every lesson's answers can then reach it."""

    @property
    def reference_name(self) -> str:
        return self.reference or self.function


@dataclass(frozen=True)
class Forbidden:
    """A lesson's rule against library functions in its graded functions (the lesson's
    "Allowed tools"), enforced by what the answers call at run time: a spec that sets
    ``FORBIDDEN = Forbidden(calls, rule)`` has each of ``calls`` trapped before the notebook
    runs (autograder.harness.forbid), in the grader's scoring run and in ``rlcourse check``.
    A question whose function reaches one of them scores 0 (``forbidden_call``), with ``rule``
    in the feedback. What no run-time rule sees: the library's source copied into the
    notebook (that is copying, for a reader to find)."""

    calls: tuple[str, ...]
    """``module:qualname`` of each forbidden function, e.g. ``"scipy.stats:ttest_ind"``."""
    rule: str
    """The rule in the lesson's words, e.g. "write the test with numpy and scipy.stats.t"."""

    def harness_calls(self, mode: str) -> list[dict[str, str]]:
        """What autograder.harness.forbid needs, in ``mode`` ``"block"`` or ``"watch"``."""
        return [{"target": target, "error": FORBIDDEN_ERROR, "mode": mode,
                 "message": f"{target.replace(':', '.')} is not allowed in this lesson's graded functions: {self.rule}"}
                for target in self.calls]

    def named(self) -> str:
        return ", ".join(target.replace(":", ".") for target in self.calls)


# --------------------------------------------------------------------------- the course secret

SECRET_ENV = "RLCOURSE_SECRET"
SECRET_FILE = ".rlcourse-secret"
DEFAULT_SECRET = "rlcourse-public-default"
"""The secret when none is set: fine for practice and for tests, but public, so anyone can
compute the hidden inputs it gives. An instructor grading a class sets their own."""


def course_secret(course_root: Path | None = None) -> tuple[str, str]:
    """The course secret and where it came from: ``$RLCOURSE_SECRET``, else the first line of
    ``<course root>/.rlcourse-secret`` (kept out of version control), else the public default."""
    value = os.environ.get(SECRET_ENV, "").strip()
    if value:
        return value, f"${SECRET_ENV}"
    if course_root is not None:
        path = Path(course_root) / SECRET_FILE
        if path.is_file():
            lines = path.read_text(encoding="utf-8").splitlines()
            if lines and lines[0].strip():
                return lines[0].strip(), str(path)
    return DEFAULT_SECRET, "the public default"


def hidden_rng(secret: str, lesson: str, grade_id: str) -> np.random.Generator:
    """The generator a question's hidden cases are drawn from: one stream per (secret, lesson,
    question), so grades are reproducible given the secret and questions do not share inputs."""
    digest = hashlib.sha256("\0".join((secret, lesson, grade_id)).encode()).digest()
    return np.random.default_rng(int.from_bytes(digest, "little"))


def draw_cases(question: GradedQuestion, secret: str, lesson: str) -> list[Case]:
    """``question``'s hidden cases for this course secret."""
    if len(inspect.signature(question.cases).parameters) != 1:
        raise TypeError(f"{lesson}: the cases of {question.grade_id} must take one argument, the generator "
                        "the hidden inputs are drawn from (def cases(rng): ...)")
    cases = list(question.cases(hidden_rng(secret, lesson, question.grade_id)))
    if not cases or not all(isinstance(c, Case) for c in cases):
        raise TypeError(f"{lesson}: the cases of {question.grade_id} must be a non-empty list of Case")
    return cases


def find_spec(lesson: str, course_root: Path | None = None) -> Path | None:
    candidates = []
    if course_root is not None:
        candidates.append(Path(course_root) / "grading" / f"{lesson}.py")
    candidates.append(SPEC_DIR / f"{lesson}.py")
    return next((c for c in candidates if c.is_file()), None)


def all_specs(course_root: Path | None = None) -> dict[str, Path]:
    """Lesson id → grading spec, for every lesson that has one (a course's own ``grading/``
    folder overrides the built-in specs of the same lesson)."""
    found = {p.stem: p for p in sorted(SPEC_DIR.glob("[!_]*.py"))}
    if course_root is not None and (Path(course_root) / "grading").is_dir():
        found.update({p.stem: p for p in sorted((Path(course_root) / "grading").glob("[!_]*.py"))})
    return found


def _load_module(path: Path) -> ModuleType:
    # Lesson ids start with digits, so they are loaded by path rather than imported by name.
    spec = importlib.util.spec_from_file_location(f"_rlcourse_spec_{path.stem}", path)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot load grading spec {path}")
    module: ModuleType = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def load_spec(path: Path) -> list[GradedQuestion]:
    return list(_load_module(path).QUESTIONS)


def load_forbidden(path: Path | None) -> Forbidden | None:
    """The spec's ``FORBIDDEN`` rule, if any, each call checked to be one the harness can trap."""
    if path is None:
        return None
    rule = getattr(_load_module(path), "FORBIDDEN", None)
    if rule is None:
        return None
    if not isinstance(rule, Forbidden) or not rule.calls:
        raise ValueError(f"{path}: FORBIDDEN must be a Forbidden(calls, rule) naming at least one function")
    for target in rule.calls:
        try:
            found = trap_points(target)
        except (ImportError, AttributeError) as exc:
            raise ValueError(f"{path}: FORBIDDEN names {target}, which does not exist here ({exc})") from None
        if not found:
            raise ValueError(f"{path}: FORBIDDEN names {target}, which is not a Python function the grader can "
                             "trap; name the Python function that does the work")
    return rule


# --------------------------------------------------------------------------- encoding


def encode(value: Any) -> Any:
    """Trusted hidden inputs → the harness's JSON encoding."""
    if isinstance(value, Tensor):
        array = encode(np.asarray(value.values))
        return {"__tensor__": value.dtype, "shape": array["shape"], "b64": array["b64"], "data": array["__nd__"],
                "requires_grad": value.requires_grad}
    if isinstance(value, TorchRng):
        return {"__torch_rng__": value.seed}
    if isinstance(value, Module):
        return {"__module__": [encode(t) for t in value.parameters]}
    if isinstance(value, Statistic):
        return {"__statistic__": value.name}
    if isinstance(value, np.ndarray):
        kind = value.dtype.kind
        dtype = "<f8" if kind == "f" else "|b1" if kind == "b" else "<i8"
        raw = np.ascontiguousarray(value.astype(dtype)).tobytes()
        return {"__nd__": dtype, "shape": list(value.shape), "b64": base64.b64encode(raw).decode()}
    if isinstance(value, Rng):
        return {"__rng__": value.seed}
    if isinstance(value, tuple):
        return {"__tuple__": [encode(v) for v in value]}
    if isinstance(value, list):
        return [encode(v) for v in value]
    if isinstance(value, dict):
        return {str(k): encode(v) for k, v in value.items()}
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return {"__float__": repr(value)}
    return value


def encode_case(case: Case) -> dict[str, Any]:
    """A hidden case as the harness's ``call_case`` reads it."""
    return {"args": encode(list(case.args)), "kwargs": encode(case.kwargs), "repeat": case.repeat,
            "report": list(case.report), "grads": list(case.grads), "grads_of": list(case.grads_of),
            "attributes": list(case.attributes)}


@dataclass(frozen=True)
class Rng:
    """Placeholder for a ``numpy.random.default_rng(seed)`` argument, built in the sandbox."""

    seed: int


@dataclass(frozen=True)
class TorchRng:
    """Placeholder for a ``torch.Generator().manual_seed(seed)`` argument, built in the sandbox."""

    seed: int


TENSOR_DTYPES = ("float32", "float64", "int64", "bool")


@dataclass(frozen=True)
class Tensor:
    """A torch tensor argument of a hidden case, built in the sandbox from ``values``."""

    values: Any
    dtype: str = "float32"
    requires_grad: bool = False

    def __post_init__(self) -> None:
        if self.dtype not in TENSOR_DTYPES:
            raise ValueError(f"Tensor dtype must be one of {TENSOR_DTYPES}, got {self.dtype!r}")


@dataclass(frozen=True)
class Module:
    """A ``torch.nn.Module`` argument whose ``parameters()`` are these :class:`Tensor`, in
    order, built in the sandbox; as a ``Case.report`` argument it comes back as a
    :class:`ModuleValue`."""

    parameters: tuple[Tensor, ...]

    def __post_init__(self) -> None:
        if not self.parameters or not all(isinstance(t, Tensor) and t.dtype.startswith("float")
                                          for t in self.parameters):
            raise ValueError("Module parameters must be a non-empty tuple of float Tensor")


@dataclass(frozen=True)
class Statistic:
    """A function argument, by name (``autograder.harness.statistic_function``): the
    sandbox passes the function, since a function cannot cross as data."""

    name: str

    def __post_init__(self) -> None:
        if self.name not in STATISTICS:
            raise ValueError(f"Statistic must be one of {STATISTICS}, got {self.name!r}")

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        """The same function, on the grader's side (for the reference's answer)."""
        return statistic_function(self.name, np)(*args, **kwargs)


def decode(value: Any, depth: int = 0) -> Any:
    """Untrusted JSON from the harness → plain values; anything unexpected becomes Rejected."""
    if depth > 10:
        return Rejected("too deeply nested")
    if value is None or type(value) in (bool, int, str):
        return value
    if type(value) is float:
        return value
    if type(value) is list:
        return [decode(v, depth + 1) for v in value]
    if type(value) is dict:
        if set(value) == {"__float__"} and type(value["__float__"]) is str:
            try:
                return float(value["__float__"])
            except ValueError:
                return Rejected("number")
        if set(value) == {"__dict__"} and type(value["__dict__"]) is list:
            items = value["__dict__"]
            if not all(type(i) is list and len(i) == 2 and type(i[0]) is str for i in items):
                return Rejected("value")
            return {k: decode(v, depth + 1) for k, v in items}
        if (set(value) == {"__module__", "kept"} and type(value["__module__"]) is list
                and type(value["kept"]) is list and all(type(k) is bool for k in value["kept"])
                and len(value["kept"]) == len(value["__module__"])):
            return ModuleValue([decode(t, depth + 1) for t in value["__module__"]], value["kept"])
        if set(value) == {"__reject__"}:
            return Rejected(_REJECTED.get(str(value["__reject__"]), "a value of another type"))
        if set(value) == {"__tensor__", "shape", "b64", "data", "requires_grad"}:
            if value["__tensor__"] not in _TENSOR_NAMES or type(value["requires_grad"]) is not bool:
                return Rejected("a tensor of an unsupported dtype")
            array = decode({"__nd__": value["data"], "shape": value["shape"], "b64": value["b64"]}, depth + 1)
            if isinstance(array, Rejected):
                return array
            return TensorValue(array, value["__tensor__"], value["requires_grad"])
        if set(value) == {"__nd__", "shape", "b64"} and value["__nd__"] in _DTYPES:
            shape = value["shape"]
            if type(shape) is not list or not all(type(n) is int and n >= 0 for n in shape):
                return Rejected("array with a bad shape")
            try:
                raw = base64.b64decode(str(value["b64"]), validate=True)
                array = np.frombuffer(raw, dtype=_DTYPES[value["__nd__"]]).copy()
                return array.reshape(shape)
            except ValueError:
                return Rejected("array whose data does not match its shape")
    return Rejected("value")


def decode_output(event: dict[str, Any] | None) -> Output:
    """One case's payload from the harness (untrusted) as an :class:`Output`; ``error`` is
    already what feedback may show (:func:`shown_error`)."""
    if event is None:
        return Output([], [], "no result (the process stopped)")
    returns = event.get("returns")
    after = event.get("after")
    grads = event.get("grads")
    attributes = event.get("attributes")
    error = event.get("error")
    if event.get("encode_error") or event.get("garbage"):
        return Output([], [], "a result the grader could not read")
    return Output(
        decode(returns) if type(returns) is list else [],
        decode(after) if type(after) is list else [],
        shown_error(error) if error is not None else None,
        where_of(event.get("where")),
        decode(grads) if type(grads) is list else [],
        decode(attributes) if type(attributes) is list else [],
    )


def where_of(value: Any) -> tuple[str, int] | None:
    """A ``{"cell": id, "line": n}`` from the harness as (cell id, line), or None."""
    if type(value) is dict and type(value.get("cell")) is str and type(value.get("line")) is int:
        return value["cell"][:100], value["line"]
    return None


# --------------------------------------------------------------------------- checks


def describe(value: Any) -> str:
    """What kind of value came back, in words that carry nothing of the hidden inputs."""
    if isinstance(value, np.ndarray):
        return f"an array of {value.ndim} dimension{'s' if value.ndim != 1 else ''}"
    if isinstance(value, Rejected):
        return value.what
    if isinstance(value, TensorValue):
        return f"a {value.dtype} tensor of {value.array.ndim} dimension{'s' if value.array.ndim != 1 else ''}"
    if isinstance(value, list):
        return "a list" if len(value) > 3 else f"a sequence of length {len(value)}"
    return f"a {type(value).__name__}"


def single(output: Output) -> Any:
    if output.error:
        raise Mismatch(f"raised {output.error}")
    if len(output.returns) != 1:
        raise Mismatch("no value came back")
    return output.returns[0]


def as_array(value: Any, shape: tuple[int, ...], what: str, integer: bool = False) -> np.ndarray:
    """An exact float64 (or int64) array of ``shape`` from plain decoded data, else Mismatch."""
    if isinstance(value, Rejected):
        raise Mismatch(f"{what}: returned {value!r}, expected numbers")
    if isinstance(value, (int, float, bool)) and shape == ():
        value = np.asarray(value)
    if isinstance(value, list):
        flat = _flatten(value)
        if flat is None:
            raise Mismatch(f"{what}: returned {describe(value)} that does not hold only numbers")
        value = np.asarray(value, dtype=float)
    if not isinstance(value, np.ndarray) or type(value) is not np.ndarray:
        raise Mismatch(f"{what}: returned {describe(value)}, expected an array of shape {shape}")
    if value.shape != shape:
        raise Mismatch(f"{what}: {shown_shape(value.shape, shape)}, expected shape {shape}")
    if value.dtype == np.bool_:
        raise Mismatch(f"{what}: booleans, expected numbers")
    out = value.astype(np.float64)
    if not np.all(np.isfinite(out)):
        raise Mismatch(f"{what}: contains NaN or infinity")
    if integer:
        if not np.array_equal(out, np.round(out)):
            raise Mismatch(f"{what}: expected integers (action indices)")
        return out.astype(np.int64)
    return out


def _flatten(value: list[Any]) -> list[float] | None:
    out: list[float] = []
    for v in value:
        if isinstance(v, list):
            inner = _flatten(v)
            if inner is None:
                return None
            out += inner
        elif type(v) in (int, float):
            out.append(float(v))
        else:
            return None
    return out


def expect_close(got: np.ndarray, want: np.ndarray, what: str, atol: float = 1e-8, rtol: float = 1e-8) -> None:
    want = np.asarray(want, dtype=np.float64)
    if got.shape != want.shape or not np.allclose(got, want, atol=atol, rtol=rtol):
        raise Mismatch(f"{what}: wrong values")


def as_tensor(value: Any, shape: tuple[int, ...], what: str,
              dtypes: tuple[str, ...] = ("float32", "float64"), or_array: bool = False) -> np.ndarray:
    """A torch tensor's values as float64, if ``value`` is a tensor of one of ``dtypes`` and of
    ``shape`` with finite values (or, with ``or_array``, such a numpy array), else Mismatch."""
    if or_array and not isinstance(value, TensorValue):
        return as_array(value, shape, what)
    if not isinstance(value, TensorValue):
        raise Mismatch(f"{what}: returned {describe(value)}, expected a torch tensor")
    if value.dtype not in dtypes:
        raise Mismatch(f"{what}: a {value.dtype} tensor, expected {' or '.join(dtypes)}")
    return as_array(value.array, shape, what)


def as_number(value: Any, what: str) -> float:
    if type(value) in (int, float) and not isinstance(value, bool):
        number = float(value)
    elif type(value) is np.ndarray and value.shape == () and value.dtype != np.bool_:
        number = float(value.item())
    else:
        raise Mismatch(f"{what}: returned {describe(value)}, expected one number")
    if not math.isfinite(number):
        raise Mismatch(f"{what}: NaN or infinity")
    return number


def as_int(value: Any, what: str) -> int:
    if type(value) is not int:
        raise Mismatch(f"{what}: returned {describe(value)}, expected an int")
    return value


def pair(output: Output, what: str) -> tuple[Any, Any]:
    value = single(output)
    if not isinstance(value, list) or len(value) != 2:
        raise Mismatch(f"{what}: return (V, pi), got {describe(value)}")
    return value[0], value[1]


def same_as(reference: Callable[..., Any], inputs: Sequence[tuple[Any, ...]], label: str,
            atol: float = 1e-8, rtol: float = 1e-8) -> list[Case]:
    """Hidden cases for a function of plain inputs: each returns what ``reference`` returns on
    the same inputs (a number, or an array of its shape), within the tolerances."""
    cases = []
    for k, args in enumerate(inputs):
        want = np.asarray(reference(*copy.deepcopy(args)), dtype=np.float64)
        what = f"{label} ({k + 1} of {len(inputs)})"

        def check(case: Case, out: Output, want: np.ndarray = want, what: str = what) -> None:
            got = as_array(single(out), want.shape, what)
            expect_close(got, want, what, atol=atol, rtol=rtol)

        cases.append(Case(what, tuple(args), check))
    return cases


def gradient(value: Any, shape: tuple[int, ...], what: str) -> np.ndarray:
    """A gradient the sandbox sent back (``Case.grads``) as an array of ``shape``; zeros where
    none flowed (None)."""
    return np.zeros(shape) if value is None else as_tensor(value, shape, what)


def modified(output: Output, originals: Sequence[np.ndarray]) -> bool:
    """Did the call change one of its tensor arguments sent back by ``Case.report``?"""
    return len(output.after) != len(originals) or not all(
        isinstance(got, TensorValue) and got.array.shape == want.shape and np.array_equal(got.array, want)
        for got, want in zip(output.after, originals, strict=False))


def unchanged(output: Output, originals: Sequence[np.ndarray], what: str) -> None:
    if len(output.after) != len(originals):
        raise Mismatch(f"{what}: the inputs could not be read back after the call")
    for got, want in zip(output.after, originals, strict=True):
        if not isinstance(got, np.ndarray) or got.shape != want.shape or not np.array_equal(got, want):
            raise Mismatch(f"{what}: the input arrays were modified")


__all__ = [
    "DEFAULT_SECRET",
    "Case",
    "Example",
    "Forbidden",
    "GradedQuestion",
    "Mismatch",
    "Output",
    "Rejected",
    "Rng",
    "TorchRng",
    "TensorValue",
    "Tensor",
    "Module",
    "ModuleValue",
    "Statistic",
    "encode_case",
    "KNOWN_ERRORS",
    "all_specs",
    "as_array",
    "as_int",
    "as_number",
    "as_tensor",
    "decode",
    "decode_output",
    "encode",
    "expect_close",
    "gradient",
    "modified",
    "course_secret",
    "draw_cases",
    "find_spec",
    "hidden_rng",
    "load_forbidden",
    "load_spec",
    "pair",
    "same_as",
    "shown_error",
    "shown_shape",
    "single",
    "unchanged",
    "where_of",
]
