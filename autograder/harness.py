"""The untrusted half of hardened grading: runs *inside* the sandbox, next to student code.

This file is copied into the sandbox on its own (the rest of ``autograder/``, with the
grading specs and their hidden inputs, is never visible there), so it imports only the
standard library and numpy. Nothing it reports is trusted: it only carries plain data
(numbers, arrays as bytes, short strings) from the student's functions to the grader, which
re-checks every type and decides every score itself (autograder.hardened).

Protocol (one JSON object per line): the grader writes requests on stdin, the harness
writes events on the file descriptor named by its first argument.

- stdin ``{"cells": [...], "tripwire": [...], "uid": int|null, "workdir": str, "submission": str}``
  then, after the harness's ``ready`` event, one ``{"q": id, "fn": name, "cases": [...]}``
  per question (sent only when that question starts, so cell code never sees hidden
  inputs) and finally ``{"done": true}``.
- result fd ``{"ev": "cell", "i": n, "phase": "start"|"end", ...}``, ``{"ev": "ready"}``,
  ``{"ev": "case", "q": id, "k": n, ...}``, ``{"ev": "qend", "q": id, "tripwire": [...]}``.
"""

from __future__ import annotations

import base64
import builtins
import ctypes
import io
import json
import os
import shutil
import sys
import traceback
from typing import Any

RESULT_FD = int(sys.argv[1]) if len(sys.argv) > 1 else 3
MAX_TEXT = 2000
MAX_ELEMENTS = 2_000_000
MAX_DEPTH = 8
_NETWORK_EVENTS = ("socket.connect", "socket.bind", "socket.sendto", "socket.getaddrinfo")


def _no_network(event: str, args: tuple[Any, ...]) -> None:
    # Defence in depth: the sandbox has no network namespace route anyway. Audit hooks cannot
    # be removed by later code, unlike a monkeypatched socket module.
    if event in _NETWORK_EVENTS:
        raise PermissionError("network access is disabled while grading")


def _drop_privileges(uid: int | None) -> None:
    if uid is None:
        return
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(38, 1, 0, 0, 0)  # PR_SET_NO_NEW_PRIVS: setuid binaries cannot give root back
    os.setgroups([])
    os.setgid(uid)
    os.setuid(uid)


class _Channel:
    """Writes events on the result fd; keeps its own references so student code rebinding json/os
    names cannot reach them (it can still write to the fd: that only fakes its own values)."""

    def __init__(self) -> None:
        self._write, self._dumps, self._exit, self._getpid = os.write, json.dumps, os._exit, os.getpid
        self._pid = self._getpid()
        self._builtins = dict(vars(builtins))

    def send(self, **event: Any) -> None:
        if self._getpid() != self._pid:  # a process forked by student code never reports
            self._exit(0)
        # json looks builtins up at call time: a cell that rebinds e.g. builtins.isinstance
        # must not break the report of what it did
        vars(builtins).update(self._builtins)
        data = (self._dumps(event) + "\n").encode()
        while data:
            data = data[self._write(RESULT_FD, data) :]


class _Bounded(io.TextIOBase):
    """A text sink keeping the first MAX_TEXT characters (a 100 MB print costs nothing)."""

    def __init__(self) -> None:
        self.parts: list[str] = []
        self.size = 0

    def write(self, text: str) -> int:
        if self.size < MAX_TEXT:
            self.parts.append(str(text)[: MAX_TEXT - self.size])
            self.size += len(self.parts[-1])
        return len(text)

    def text(self) -> str:
        return "".join(self.parts)


def _transform(source: str) -> str:
    # Hand-written instead of IPython's TransformerManager: importing IPython costs a second
    # per submission and we execute no magics (``%matplotlib inline`` is a no-op under Agg).
    if source.lstrip().startswith("%%"):
        return "pass"
    lines = []
    for line in source.split("\n"):
        stripped = line.lstrip()
        if stripped.startswith(("%", "!")):
            line = line[: len(line) - len(stripped)] + "pass"
        lines.append(line)
    return "\n".join(lines)


def _error_text(exc: BaseException, with_message: bool) -> str:
    name = type(exc).__name__
    if not with_message:
        return name
    try:
        message = str(exc)
    except BaseException:  # a student exception whose __str__ raises
        message = ""
    return f"{name}: {message}"[:MAX_TEXT] if message else name


def _install_tripwire(names: list[str], calls: set[str], armed: list[bool]) -> None:
    """Wrap the reference implementations so that calls made while a student function runs
    on hidden inputs are recorded.

    Every ``rlcourse`` module is covered, whenever it is imported: the ones already loaded
    now, and any later one through an import hook (installed before student code runs, so
    ``f = rlcourse.td3.f`` or ``from rlcourse.dqn import f`` bind the wrapper). Modules are
    not imported eagerly: torch alone would add seconds to every submission.
    """
    import functools
    import importlib.abc

    wrapped: dict[int, Any] = {}

    def wrap_module(module: Any) -> None:
        for name in names:
            fn = getattr(module, name, None)
            if not callable(fn) or getattr(fn, "__rlcourse_tripwire__", False):
                continue
            if id(fn) not in wrapped:

                def wrapper(*args: Any, __fn: Any = fn, __name: str = name, **kwargs: Any) -> Any:
                    if armed[0]:
                        calls.add(__name)
                    return __fn(*args, **kwargs)

                wrapper = functools.wraps(fn)(wrapper)
                wrapper.__rlcourse_tripwire__ = True  # type: ignore[attr-defined]
                wrapped[id(fn)] = wrapper
            setattr(module, name, wrapped[id(fn)])

    def ours(name: str) -> bool:
        return name == "rlcourse" or name.startswith("rlcourse.")

    for module_name, module in list(sys.modules.items()):
        if ours(module_name) and module is not None:
            wrap_module(module)

    class _Loader(importlib.abc.Loader):
        def __init__(self, inner: Any) -> None:
            self.inner = inner

        def create_module(self, spec: Any) -> Any:
            return self.inner.create_module(spec)

        def exec_module(self, module: Any) -> None:
            self.inner.exec_module(module)
            wrap_module(module)
            # a package re-exports names imported from submodules wrapped before it finished
            for module_name, loaded in list(sys.modules.items()):
                if ours(module_name) and loaded is not None:
                    wrap_module(loaded)

    class _Finder(importlib.abc.MetaPathFinder):
        def find_spec(self, fullname: str, path: Any, target: Any = None) -> Any:
            if not ours(fullname):
                return None
            for finder in sys.meta_path:
                if finder is self or not hasattr(finder, "find_spec"):
                    continue
                spec = finder.find_spec(fullname, path, target)
                if spec is not None:
                    if spec.loader is not None:
                        spec.loader = _Loader(spec.loader)
                    return spec
            return None

    sys.meta_path.insert(0, _Finder())


def _use_reference_helpers(namespace: dict[str, Any], helpers: list[str]) -> dict[str, Any]:
    """Point the notebook's ``name`` at ``module.attr`` for each ``"name=module:attr"`` (or
    ``"module:name"``); returns what to put back. A helper that cannot be imported is left as
    the student wrote it."""
    import importlib

    saved: dict[str, Any] = {}
    for item in helpers:
        name, _, target = str(item).rpartition("=")
        module_name, _, attr = target.partition(":")
        name = name or attr
        try:
            reference = getattr(importlib.import_module(module_name), attr)
        except Exception:
            continue
        if name in namespace:
            saved[name] = namespace[name]
            namespace[name] = reference
    return saved


class Encoder:
    """Student values → plain JSON data. Only exact builtin/numpy types cross; anything else
    (subclasses, objects with lying ``__eq__``/``__float__``) becomes a rejection note."""

    def __init__(self) -> None:
        import numpy as np

        self.np = np
        self.ndarray = np.ndarray
        self.scalars = (np.float64, np.float32, np.float16, np.int64, np.int32, np.int16, np.int8,
                        np.uint8, np.uint16, np.uint32, np.uint64, np.bool_)
        self.type = builtins.type
        self.count = 0

    def __call__(self, value: Any, depth: int = 0) -> Any:
        kind = self.type(value)
        if value is None or kind in (bool, str):
            return value if kind is not str else value[:MAX_TEXT]
        if kind is int:
            return value if abs(value) < 2**62 else {"__float__": repr(float(value))}
        if kind is float:
            return value if value == value and abs(value) != float("inf") else {"__float__": repr(value)}
        if kind in self.scalars:
            return self(value.item(), depth)
        if kind is self.ndarray:
            if value.dtype.kind not in "biuf" or value.size > MAX_ELEMENTS:
                return {"__reject__": f"ndarray of dtype {value.dtype}, shape {value.shape}"}
            self.count += value.size
            if value.dtype.kind == "f":
                data, dtype = value.astype("<f8"), "<f8"
            elif value.dtype.kind == "b":
                data, dtype = value.astype("|b1"), "|b1"
            else:
                data, dtype = value.astype("<i8"), "<i8"
            raw = self.np.ascontiguousarray(data).tobytes()
            return {"__nd__": dtype, "shape": list(value.shape), "b64": base64.b64encode(raw).decode()}
        if kind in (list, tuple) and depth < MAX_DEPTH and len(value) <= MAX_ELEMENTS:
            return [self(v, depth + 1) for v in value]
        return {"__reject__": f"{kind.__module__}.{kind.__qualname__}"}


def decode_input(value: Any, np: Any, rngs: dict[str, Any]) -> Any:
    """Hidden inputs from the grader (trusted data, same encoding, plus generators)."""
    if isinstance(value, list):
        return [decode_input(v, np, rngs) for v in value]
    if isinstance(value, dict):
        if "__nd__" in value:
            raw = base64.b64decode(value["b64"])
            return np.frombuffer(raw, dtype=value["__nd__"]).reshape(value["shape"]).copy()
        if "__rng__" in value:
            return np.random.default_rng(value["__rng__"])
        if "__float__" in value:
            return float(value["__float__"])
        if "__tuple__" in value:
            return tuple(decode_input(v, np, rngs) for v in value["__tuple__"])
        return {k: decode_input(v, np, rngs) for k, v in value.items()}
    return value


def main() -> None:
    import signal

    # Writes past the file-size limit then fail with EFBIG instead of killing the process
    # (bubblewrap resets the signal dispositions the grader set).
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    channel = _Channel()
    stdin = sys.stdin
    setup = json.loads(stdin.readline())
    _drop_privileges(setup.get("uid"))
    workdir, submission = setup["workdir"], setup.get("submission")
    if submission and os.path.isdir(submission) and os.path.realpath(submission) != os.path.realpath(workdir):
        # Entry by entry: the top folder is a tmpfs mount point whose mode we may not copy.
        for name in os.listdir(submission):
            src, dst = os.path.join(submission, name), os.path.join(workdir, name)
            if os.path.isdir(src) and not os.path.islink(src):
                shutil.copytree(src, dst, symlinks=True)
            else:
                shutil.copy(src, dst, follow_symlinks=False)
    os.chdir(workdir)
    # The submission folder is the cwd but never on sys.path (python -I, and "" removed):
    # a shipped numpy.py, rlcourse/ or sitecustomize.py is never imported.
    sys.path[:] = [p for p in sys.path if p not in ("", ".", workdir, os.getcwd())]
    sys.addaudithook(_no_network)

    import numpy as np

    calls: set[str] = set()
    armed = [False]
    _install_tripwire(list(setup.get("tripwire", [])), calls, armed)
    encode = Encoder()
    namespace: dict[str, Any] = {"__name__": "__main__", "__builtins__": builtins}
    real_stdout, real_stderr = sys.stdout, sys.stderr

    for i, cell in enumerate(setup["cells"]):
        if cell.get("skip"):
            continue
        channel.send(ev="cell", i=i, phase="start")
        captured = _Bounded()
        error = None
        if cell["kind"] == "check":
            sys.stdout = captured
        try:
            code = compile(_transform(cell["source"]), f"<cell {cell['id']}>", "exec")
            exec(code, namespace)
        except BaseException as exc:  # SystemExit and KeyboardInterrupt too: a cell failed
            error = _error_text(exc, with_message=True)
            if cell["kind"] != "check":
                try:
                    traceback.print_exc(limit=3, file=real_stderr)
                except BaseException:  # the log is full (file-size limit): not our problem
                    pass
        finally:
            sys.stdout, sys.stderr = real_stdout, real_stderr
        channel.send(ev="cell", i=i, phase="end", error=error, out=captured.text())

    channel.send(ev="ready")
    while True:
        line = stdin.readline()
        if not line:
            break
        request = json.loads(line)
        if request.get("done"):
            break
        qid, fn_name = request["q"], request["fn"]
        fn = namespace.get(fn_name)
        calls.clear()
        saved = _use_reference_helpers(namespace, request.get("helpers", []))
        for k, case in enumerate(request["cases"]):
            if not callable(fn):
                channel.send(ev="case", q=qid, k=k, error=f"NameError: {fn_name} is not defined")
                continue
            rngs: dict[str, Any] = {}
            args = decode_input(case.get("args", []), np, rngs)
            kwargs = decode_input(case.get("kwargs", {}), np, rngs)
            returns, error = [], None
            armed[0] = True
            try:
                for _ in range(int(case.get("repeat", 1))):
                    returns.append(fn(*args, **kwargs))
            except BaseException as exc:  # hidden inputs: say only the exception's type
                error = _error_text(exc, with_message=False)
            finally:
                armed[0] = False
                sys.stdout, sys.stderr = real_stdout, real_stderr
            try:
                encode.count = 0
                payload = {
                    "returns": [encode(r) for r in returns],
                    "after": [encode(args[j]) for j in case.get("report", [])],
                }
            except BaseException as exc:
                payload = {"returns": [], "after": [], "encode_error": type(exc).__name__}
            channel.send(ev="case", q=qid, k=k, error=error, **payload)
        namespace.update(saved)
        channel.send(ev="qend", q=qid, tripwire=sorted(calls))
    channel.send(ev="bye")
    sys.stdout.flush()
    os._exit(0)  # skip student atexit handlers and threads


if __name__ == "__main__":
    main()
