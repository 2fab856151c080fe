"""The untrusted half of hardened grading: runs *inside* the sandbox, next to student code.

This file is mounted into the sandbox on its own (the rest of ``autograder/``, with the
grading specs, is never visible there), so it imports only the standard library, and numpy
in the part that runs student code. Nothing it reports about the student's values is
trusted: the grader re-checks every type and decides every score itself
(autograder.hardened).

Two processes, so that student code cannot write the result channel:

- the **courier** (this process, as started) drops to the sandbox's uid, makes itself
  non-dumpable (another process of the same uid can then neither ptrace it nor open its
  file descriptors through ``/proc``), and forks
- the **runner**, which closes the result channel and stdin before it runs any student code
  and talks to the courier over a socket pair.

The courier alone writes events, and frames each one itself: it knows which cell or case
comes next, so a runner can only send the payload of the step it is in (a forged
"question finished" or a result for another question cannot be expressed). Each payload is
capped in size, and so is their total; a runner that floods or breaks the protocol is
killed, which the grader reads as a crash of the current step.

Protocol (one JSON object per line): the grader writes requests on stdin, the courier
writes events on the file descriptor named by its first argument.

- stdin ``{"cells": [...], "uid": int|null, "workdir": str, "submission": str,
  "file_bytes": int, "forbidden": [...], "torch": bool}`` (a cell may carry ``standins`` to
  put in place while it runs; ``forbidden``: the calls to trap before any cell runs, see
  :func:`forbid`; ``torch``: hidden inputs or results may be tensors, see :class:`TorchParts`),
  then, after the ``ready`` event, one ``{"q": id, "fn": name,
  "cases": [...], "standins": [...]}`` per question (sent only when that question starts,
  so cell code never sees hidden inputs) and finally ``{"done": true}``;
- result fd ``{"ev": "cell", "i": n, "phase": "start"}``, ``{"ev": "cell", "i": n,
  "phase": "end", "data": "<runner's JSON>"}``, ``{"ev": "ready"}``, ``{"ev": "case",
  "q": id, "k": n, "data": "<runner's JSON>"}``, ``{"ev": "qend", "q": id}``, ``{"ev": "bye"}``.
"""

from __future__ import annotations

import base64
import builtins
import ctypes
import io
import json
import os
import resource
import shutil
import signal
import socket
import sys
import traceback
from typing import Any

RESULT_FD = 3
"""The result channel's file descriptor (the first argument, when run as a script)."""
MAX_TEXT = 2000
MAX_ELEMENTS = 2_000_000
MAX_DEPTH = 8
MAX_MESSAGE_BYTES = 48 << 20
"""One payload from the runner (the largest honest one, a few arrays, is under 1 MiB)."""
MAX_TOTAL_BYTES = 96 << 20
"""All payloads of one session together."""
_NETWORK_EVENTS = ("socket.connect", "socket.bind", "socket.sendto", "socket.getaddrinfo")
PR_SET_DUMPABLE, PR_SET_NO_NEW_PRIVS = 4, 38
_ABSENT = object()


def _no_network(event: str, args: tuple[Any, ...]) -> None:
    # Defence in depth: the sandbox has no network namespace route anyway. Audit hooks cannot
    # be removed by later code, unlike a monkeypatched socket module.
    if event in _NETWORK_EVENTS:
        raise PermissionError("network access is disabled while grading")


def _prctl(option: int, value: int) -> None:
    ctypes.CDLL(None, use_errno=True).prctl(option, value, 0, 0, 0)


def _drop_privileges(uid: int | None) -> None:
    if uid is None:
        return
    _prctl(PR_SET_NO_NEW_PRIVS, 1)  # setuid binaries cannot give root back
    os.setgroups([])
    os.setgid(uid)
    os.setuid(uid)
    # The uid's keyrings outlive its processes; the grader clears them after each sandbox, and
    # again here in case a killed grader could not (keyctl(KEYCTL_CLEAR) by syscall number).
    number = {"x86_64": 250, "aarch64": 219}.get(os.uname().machine)
    if number is not None:
        syscall = ctypes.CDLL(None, use_errno=True).syscall
        for ring in (-4, -5):  # KEY_SPEC_USER_KEYRING, KEY_SPEC_USER_SESSION_KEYRING
            syscall(ctypes.c_long(number), ctypes.c_long(7), ctypes.c_long(ring))


def _copy_submission(submission: str | None, workdir: str) -> None:
    if not submission or not os.path.isdir(submission) or os.path.realpath(submission) == os.path.realpath(workdir):
        return
    # Entry by entry: the top folder is a tmpfs mount point whose mode we may not copy. The
    # grader made the submission folder itself: regular files and folders, no links.
    for name in os.listdir(submission):
        src, dst = os.path.join(submission, name), os.path.join(workdir, name)
        if os.path.isdir(src) and not os.path.islink(src):
            shutil.copytree(src, dst, symlinks=True)
        else:
            shutil.copy(src, dst, follow_symlinks=False)


# --------------------------------------------------------------------------- forbidden calls

FORBIDDEN_ERROR = "ForbiddenCall"
"""What a function a lesson forbids raises while answers are scored (autograder.spec.Forbidden)."""


def trap_points(target: str) -> list[Any]:
    """The functions to trap for ``target`` (``"module:qualname"``): it and every function it
    wraps (``__wrapped__``) that has no closure, so that the innermost, which does the work,
    is among them however a submission reaches it (an alias kept from before, ``__wrapped__``)."""
    import importlib
    import types

    module_name, _, qualname = target.partition(":")
    obj: Any = importlib.import_module(module_name)
    for part in qualname.split("."):
        obj = getattr(obj, part)
    found, seen = [], set()
    while isinstance(obj, types.FunctionType) and id(obj) not in seen:
        seen.add(id(obj))
        if obj.__closure__ is None:  # a code object without free variables fits in its place
            found.append(obj)
        obj = getattr(obj, "__wrapped__", None)
    return found


def _code_of(source: str) -> Any:
    namespace: dict[str, Any] = {}
    exec(compile(source, "<forbidden call>", "exec"), namespace)
    return namespace["trapped"].__code__


def _watcher(original: Any, error: type[BaseException], message: str, answers: frozenset[str]) -> Any:
    getframe = sys._getframe

    def watch(args: tuple[Any, ...], kwargs: dict[str, Any]) -> Any:
        # Whose call is it? The nearest notebook cell or visible check up the stack decides:
        # a student's answer cell is refused; a check or an instructor's cell goes through.
        frame = getframe(2)  # above this function and the trapped one
        while frame is not None:
            name = str(frame.f_code.co_filename)
            if name.startswith("<cell "):
                if name[6:-1] in answers:
                    raise error(message)
                break
            if str(frame.f_globals.get("__name__", "")).startswith("rlcourse.checks"):
                break
            frame = frame.f_back
        return original(*args, **kwargs)

    return watch


def forbid(calls: list[dict[str, Any]], answers: frozenset[str]) -> None:
    """Trap each of ``calls`` (``{"target", "error", "message", "mode"}``) before any student
    code runs, by replacing the code of the function objects themselves (every reference to
    them, kept or not, then runs the trap). ``"block"`` (scoring): the call raises ``error``,
    wherever it comes from, and the original code is not kept anywhere a cell could find it.
    ``"watch"`` (``rlcourse check``, feedback): only a call from the student's answer cells
    raises; the visible checks, which compare with these very functions, still reach them."""
    import types

    classes: dict[str, type[BaseException]] = {}
    sources: dict[str, tuple[type[BaseException], str]] = {}  # file of a trapped function → its error
    for call in calls:
        name, message = str(call["error"]), str(call["message"])
        error = classes.setdefault(name, type(name, (Exception,), {}))
        for k, fn in enumerate(trap_points(call["target"])):
            sources.setdefault(fn.__code__.co_filename, (error, message))
            if call["mode"] == "block":
                fn.__code__ = _code_of(f"def trapped(*args, **kwargs):\n"
                                       f"    raise type({name!r}, (Exception,), {{}})({message!r})\n")
                continue
            original = types.FunctionType(fn.__code__, fn.__globals__, fn.__name__, fn.__defaults__, fn.__closure__)
            original.__kwdefaults__ = fn.__kwdefaults__
            hook = f"_rlcourse_watch_{id(fn)}_{k}"
            fn.__globals__[hook] = _watcher(original, error, message, answers)
            fn.__code__ = _code_of(f"def trapped(*args, **kwargs):\n    return {hook}(args, kwargs)\n")
    if sources:
        # Running a trapped module again (importlib.reload) would make fresh, untrapped copies.
        def no_rerun(event: str, args: tuple[Any, ...]) -> None:
            if event == "exec" and getattr(args[0], "co_filename", None) in sources:
                error, message = sources[args[0].co_filename]
                raise error(f"{message} (nor is running its module again)")

        sys.addaudithook(no_rerun)


# --------------------------------------------------------------------------- the courier


class _Lines:
    """Reads newline-terminated messages from a file descriptor, each at most
    MAX_MESSAGE_BYTES and all together at most MAX_TOTAL_BYTES."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.buffer = b""
        self.total = 0

    def next(self) -> bytes | None:
        """The next message, or None at EOF or when the limits are broken."""
        while b"\n" not in self.buffer:
            if len(self.buffer) > MAX_MESSAGE_BYTES:
                return None
            try:
                chunk = os.read(self.fd, 1 << 20)
            except OSError:
                return None
            if not chunk:
                return None
            self.total += len(chunk)
            if self.total > MAX_TOTAL_BYTES:
                return None
            self.buffer += chunk
        line, self.buffer = self.buffer.split(b"\n", 1)
        return line if len(line) <= MAX_MESSAGE_BYTES else None


def _emit(event: dict[str, Any]) -> None:
    data = (json.dumps(event) + "\n").encode()
    while data:
        data = data[os.write(RESULT_FD, data) :]


def courier(setup: dict[str, Any], stdin: Any) -> None:
    """Fork the runner and relay: requests to it, its payloads to the grader, framed here."""
    parent_end, child_end = socket.socketpair()
    pid = os.fork()
    if pid == 0:  # the runner
        parent_end.close()
        try:
            runner(setup, child_end)
        finally:
            os._exit(0)
    child_end.close()
    fd = parent_end.fileno()
    lines = _Lines(fd)

    def stop() -> None:
        # The runner broke the protocol, died or flooded: the grader sees the channel close and
        # blames the step it was in. (The sandbox kills what the runner left behind.)
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass
        os._exit(0)

    def payload() -> str:
        line = lines.next()
        if line is None:
            stop()
        return line.decode("utf-8", "replace")  # type: ignore[union-attr]

    for i, cell in enumerate(setup["cells"]):
        if cell.get("skip"):
            continue
        _emit({"ev": "cell", "i": i, "phase": "start"})
        _emit({"ev": "cell", "i": i, "phase": "end", "data": payload()})
    _emit({"ev": "ready"})
    while True:
        line = stdin.readline()
        if not line:
            break
        request = json.loads(line)
        try:
            parent_end.sendall(line.encode() if line.endswith("\n") else (line + "\n").encode())
        except OSError:
            stop()
        if request.get("done"):
            break
        for k in range(len(request["cases"])):
            _emit({"ev": "case", "q": request["q"], "k": k, "data": payload()})
        _emit({"ev": "qend", "q": request["q"]})
    _emit({"ev": "bye"})
    try:
        os.kill(pid, signal.SIGKILL)
    except OSError:
        pass
    os._exit(0)


# --------------------------------------------------------------------------- the runner


class _Channel:
    """The runner's end of the socket to the courier. Keeps its own references so that
    student code rebinding json/os names cannot break a report (what student code writes to
    the socket itself only replaces its own payload: the courier frames every message)."""

    def __init__(self, sock: socket.socket) -> None:
        self._fd = sock.fileno()
        self._sock = sock
        self._write, self._dumps, self._exit, self._getpid = os.write, json.dumps, os._exit, os.getpid
        self._pid = self._getpid()
        # the builtins module's own namespace and its contents now, before student code can rebind them
        self._namespace, self._builtins, self._update = vars(builtins), dict(vars(builtins)), dict.update
        self._pending = b""

    def send(self, **payload: Any) -> None:
        if self._getpid() != self._pid:  # a process forked by student code never reports
            self._exit(0)
        self.restore_builtins()
        data = (self._dumps(payload) + "\n").encode()
        while data:
            data = data[self._write(self._fd, data) :]

    def restore_builtins(self) -> None:
        """Undo what student code did to the builtins (json and the encoder look them up at call
        time: a cell that rebinds e.g. builtins.isinstance or len must not change the report)."""
        self._update(self._namespace, self._builtins)

    def readline(self) -> str:
        while b"\n" not in self._pending:
            chunk = self._sock.recv(1 << 20)
            if not chunk:
                return ""
            self._pending += chunk
        line, self._pending = self._pending.split(b"\n", 1)
        return line.decode()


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
    """``Type: message`` for cells (they never see hidden inputs); the type alone for hidden
    cases. The grader shows a type name only if it is one it knows (a class named after the
    hidden inputs stays unshown)."""
    name = type(exc).__name__
    if not with_message:
        return str(name)[:100]
    try:
        message = str(exc)
    except BaseException:  # a student exception whose __str__ raises
        message = ""
    return f"{name}: {message}"[:MAX_TEXT] if message else str(name)[:100]


def _where(exc: BaseException, with_text: bool, answers: frozenset[str] = frozenset()) -> dict[str, Any] | None:
    """Where in the notebook ``exc`` arose: the last frame in a cell's code (its compile name is
    ``<cell ID>``) as ``{"cell": ID, "line": n}``, preferring the student's answer cells
    (``answers``), also through the exception that caused it (a visible check re-raises the
    student's error as its own); for a SyntaxError also its column and, in a cell (never on
    hidden inputs), the offending line. None when no cell's code is involved."""
    try:
        if isinstance(exc, SyntaxError) and str(exc.filename).startswith("<cell "):
            out: dict[str, Any] = {"cell": str(exc.filename)[6:-1], "line": int(exc.lineno or 0),
                                   "offset": int(exc.offset or 0)}
            if with_text and exc.text:
                out["text"] = str(exc.text)[:MAX_TEXT]
            return out
        found: dict[str, Any] | None = None
        chain, seen = [exc], set()
        while chain:
            current = chain.pop(0)
            if current is None or id(current) in seen:
                continue
            seen.add(id(current))
            tb = current.__traceback__
            while tb is not None:
                name = str(tb.tb_frame.f_code.co_filename)
                if name.startswith("<cell "):
                    cell = name[6:-1]
                    if found is None or cell in answers or found["cell"] not in answers:
                        found = {"cell": cell, "line": int(tb.tb_lineno)}
                tb = tb.tb_next
            chain += [current.__cause__, current.__context__]
        return found
    except BaseException:  # a student exception with odd attributes
        return None


def _install_standins(namespace: dict[str, Any], standins: list[dict[str, Any]], compile_: Any,
                      exec_: Any) -> dict[str, Any]:
    """Point the notebook's ``name`` at the grader's stand-in for each entry (the reference
    function, in a private copy of its module sent for this question only); returns what to
    put back. A stand-in that fails to load is left out (the student's own function runs)."""
    import types

    saved: dict[str, Any] = {}
    for item in standins:
        name = f"_rlcourse_standin_{item['name']}"
        module = types.ModuleType(name)
        module.__package__ = item.get("package") or None
        sys.modules[name] = module  # dataclasses and pickling look a class's module up there
        try:
            exec_(compile_(item["source"], f"<stand-in for {item['name']}>", "exec"), module.__dict__)
            function = module.__dict__[item["attr"]]
        except Exception:
            traceback.print_exc(limit=3)
            continue
        saved[item["name"]] = namespace.get(item["name"], _ABSENT)
        namespace[item["name"]] = function
    return saved


def _restore(namespace: dict[str, Any], saved: dict[str, Any]) -> None:
    for name, value in saved.items():
        if value is _ABSENT:
            namespace.pop(name, None)
        else:
            namespace[name] = value


class TorchParts:
    """What the harness needs of torch, taken before any student code runs: later changes to
    ``torch.Tensor``'s Python attributes or to the module cannot change how a tensor is read."""

    def __init__(self) -> None:
        import torch

        self.torch = torch
        self.Tensor = torch.Tensor
        self.detach, self.to_numpy, self.sum = torch.Tensor.detach, torch.Tensor.numpy, torch.sum
        self.requires_grad, self.dtype = torch.Tensor.requires_grad.__get__, torch.Tensor.dtype.__get__
        self.grad, self.tensor, self.generator = torch.autograd.grad, torch.tensor, torch.Generator
        self.dtypes = {str(d).removeprefix("torch."): d
                       for d in (torch.float32, torch.float64, torch.int64, torch.bool)}
        self.Module, self.Parameter, self.ParameterList = torch.nn.Module, torch.nn.Parameter, torch.nn.ParameterList
        self.parameters = torch.nn.Module.parameters
        self.built: dict[int, Any] = {}  # the modules decode_input made, by id (kept alive here)
        self.originals: dict[int, tuple] = {}  # their Parameter objects as built, before student code ran

    def module(self, tensors: list[Any]) -> Any:
        """A ``torch.nn.Module`` whose ``parameters()`` are ``tensors``, in order (a network
        cannot cross as data; its parameters can)."""
        module = self.Module()
        module.params = self.ParameterList([self.Parameter(t, requires_grad=self.requires_grad(t)) for t in tensors])
        self.built[id(module)] = module
        self.originals[id(module)] = tuple(module.params)
        return module

    def input_grads(self, result: Any, inputs: list[Any]) -> list[Any]:
        """d sum(result) / d input for each of ``inputs`` (None where no gradient flows: an
        input the result does not depend on, or one it was detached from)."""
        if builtins.type(result) is not self.Tensor or not self.requires_grad(result):
            return [None] * len(inputs)
        return list(self.grad(self.sum(result), inputs, allow_unused=True, retain_graph=True))


class Encoder:
    """Student values → plain JSON data. Only exact builtin/numpy types cross, and exact torch
    tensors of the usual dtypes when the lesson uses torch; anything else (subclasses, objects
    with lying ``__eq__``/``__float__``) becomes a rejection."""

    def __init__(self, torch: TorchParts | None = None) -> None:
        import numpy as np

        self.np = np
        self.ndarray = np.ndarray
        self.scalars = (np.float64, np.float32, np.float16, np.int64, np.int32, np.int16, np.int8,
                        np.uint8, np.uint16, np.uint32, np.uint64, np.bool_)
        self.type = builtins.type
        self.torch = torch
        self.count = 0

    def tensor(self, value: Any) -> Any:
        t = self.torch
        dtype = str(t.dtype(value)).removeprefix("torch.")
        if dtype not in ("float16", "float32", "float64", "int8", "int16", "int32", "int64", "uint8", "bool"):
            return {"__reject__": "array"}
        array = t.to_numpy(t.detach(value))
        encoded = self(array)
        if "__nd__" not in encoded:
            return encoded
        return {"__tensor__": dtype, "shape": encoded["shape"], "b64": encoded["b64"], "data": encoded["__nd__"],
                "requires_grad": bool(t.requires_grad(value))}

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
                return {"__reject__": "array"}
            self.count += value.size
            if value.dtype.kind == "f":
                data, dtype = value.astype("<f8"), "<f8"
            elif value.dtype.kind == "b":
                data, dtype = value.astype("|b1"), "|b1"
            else:
                data, dtype = value.astype("<i8"), "<i8"
            raw = self.np.ascontiguousarray(data).tobytes()
            return {"__nd__": dtype, "shape": list(value.shape), "b64": base64.b64encode(raw).decode()}
        if self.torch is not None and kind is self.torch.Tensor:
            return self.tensor(value)
        if kind in (list, tuple) and depth < MAX_DEPTH and len(value) <= MAX_ELEMENTS:
            return [self(v, depth + 1) for v in value]
        if kind is dict and depth < MAX_DEPTH and len(value) <= MAX_ELEMENTS:
            if not all(self.type(k) is str for k in value):
                return {"__reject__": "object"}
            return {"__dict__": [[k[:MAX_TEXT], self(v, depth + 1)] for k, v in value.items()]}
        if self.torch is not None and self.torch.built.get(id(value)) is value:  # an input network
            parameters = list(self.torch.parameters(value))
            if len(parameters) > MAX_ELEMENTS or not all(
                    self.type(p) in (self.torch.Tensor, self.torch.Parameter) for p in parameters):
                return {"__reject__": "object"}
            # kept: each parameter is the object built (updated in place), not a replacement that
            # anything holding the network, such as its optimizer, would not see
            originals = self.torch.originals[id(value)]
            kept = [i < len(originals) and p is originals[i] for i, p in enumerate(parameters)]
            return {"__module__": [self.tensor(p) for p in parameters], "kept": kept}
        # The type's name is not sent: it is the student's text, and could carry hidden inputs.
        return {"__reject__": "object"}


STATISTICS = ("mean", "median", "max", "midrange")


def statistic_function(name: str, np: Any) -> Any:
    """The function a hidden case names (``spec.Statistic``): a function cannot cross as data.
    ``midrange`` has no ``axis`` argument, so an answer must apply it to one sample at a time."""
    table = {"mean": np.mean, "median": np.median, "max": np.max,
             "midrange": lambda sample: float((np.min(sample) + np.max(sample)) / 2)}
    return table[name]


def call_case(fn: Any, args: list[Any], kwargs: dict[str, Any], case: dict[str, Any],
              torch: TorchParts | None) -> tuple[list[Any], list[Any], list[Any]]:
    """Call ``fn`` as one hidden case asks: ``repeat`` times; then, of the first result, the
    gradients (``grads``: by those inputs, of the result or of the parts ``grads_of`` of a
    returned tuple, part by part) and the ``attributes`` named. Returns (returns, grads,
    attributes); the caller encodes them."""
    returns = [fn(*args, **kwargs) for _ in range(int(case.get("repeat", 1)))]
    grads: list[Any] = []
    if case.get("grads") and torch is not None:
        inputs = [args[j] for j in case["grads"]]
        parts = [returns[0]]
        if case.get("grads_of"):
            whole = returns[0]
            exact = builtins.type(whole) in (tuple, list)
            parts = [whole[i] if exact and 0 <= i < len(whole) else None for i in case["grads_of"]]
        for part in parts:
            grads += torch.input_grads(part, inputs)
    attributes = [getattr(returns[0], name) for name in case.get("attributes", [])]
    return returns, grads, attributes


def decode_input(value: Any, np: Any, torch: TorchParts | None = None) -> Any:
    """Hidden inputs from the grader (trusted data, same encoding, plus generators and tensors)."""
    if isinstance(value, list):
        return [decode_input(v, np, torch) for v in value]
    if isinstance(value, dict):
        if "__nd__" in value:
            raw = base64.b64decode(value["b64"])
            return np.frombuffer(raw, dtype=value["__nd__"]).reshape(value["shape"]).copy()
        if "__tensor__" in value:
            raw = base64.b64decode(value["b64"])
            array = np.frombuffer(raw, dtype=value["data"]).reshape(value["shape"]).copy()
            return torch.tensor(array, dtype=torch.dtypes[value["__tensor__"]], requires_grad=value["requires_grad"])
        if "__rng__" in value:
            return np.random.default_rng(value["__rng__"])
        if "__torch_rng__" in value:
            return torch.generator().manual_seed(value["__torch_rng__"])
        if "__module__" in value:
            return torch.module([decode_input(t, np, torch) for t in value["__module__"]])
        if "__statistic__" in value:
            return statistic_function(value["__statistic__"], np)
        if "__float__" in value:
            return float(value["__float__"])
        if "__tuple__" in value:
            return tuple(decode_input(v, np, torch) for v in value["__tuple__"])
        return {k: decode_input(v, np, torch) for k, v in value.items()}
    return value


def runner(setup: dict[str, Any], sock: socket.socket) -> None:
    """Run the cells, then each question's hidden cases; report only on ``sock``."""
    os.close(RESULT_FD)  # from here on only the courier can write events
    devnull = os.open(os.devnull, os.O_RDONLY)
    os.dup2(devnull, 0)
    os.close(devnull)
    sys.stdin = open(0, closefd=False)  # noqa: SIM115
    _prctl(PR_SET_DUMPABLE, 1)  # the courier stays non-dumpable; the runner need not be
    channel = _Channel(sock)
    compile_, exec_ = builtins.compile, builtins.exec  # student code may rebind the builtins
    workdir = setup["workdir"]
    os.chdir(workdir)
    # The submission folder is the cwd but never on sys.path (python -I, and "" removed):
    # a shipped numpy.py, rlcourse/ or sitecustomize.py is never imported.
    sys.path[:] = [p for p in sys.path if p not in ("", ".", workdir, os.getcwd())]
    if setup.get("path_first"):  # the scoring view of rlcourse, without a mount namespace
        sys.path.insert(0, setup["path_first"])
    sys.addaudithook(_no_network)

    import numpy as np

    torch = TorchParts() if setup.get("torch") else None  # before any cell: see TorchParts
    encode = Encoder(torch)
    answers = frozenset(str(c["id"]) for c in setup["cells"] if c.get("kind") == "solution")
    forbid(setup.get("forbidden", []), answers)
    namespace: dict[str, Any] = {"__name__": "__main__", "__builtins__": builtins}
    real_stdout, real_stderr = sys.stdout, sys.stderr

    for cell in setup["cells"]:
        if cell.get("skip"):
            continue
        captured = _Bounded()
        error, where = None, None
        if cell["kind"] == "check":
            sys.stdout = captured
        saved = _install_standins(namespace, cell.get("standins", []), compile_, exec_)
        try:
            exec_(compile_(_transform(cell["source"]), f"<cell {cell['id']}>", "exec"), namespace)
        except BaseException as exc:  # SystemExit and KeyboardInterrupt too: a cell failed
            error = _error_text(exc, with_message=True)
            where = _where(exc, with_text=True, answers=answers)
            if cell["kind"] != "check":
                try:
                    traceback.print_exc(limit=3, file=real_stderr)
                except BaseException:  # the log is full (file-size limit): not our problem
                    pass
        finally:
            sys.stdout, sys.stderr = real_stdout, real_stderr
            _restore(namespace, saved)
        channel.send(error=error, where=where, out=captured.text())

    while True:
        line = channel.readline()
        if not line:
            break
        request = json.loads(line)
        if request.get("done"):
            break
        fn_name = request["fn"]
        saved = _install_standins(namespace, request.get("standins", []), compile_, exec_)
        fn = namespace.get(fn_name)
        for case in request["cases"]:
            if not callable(fn):
                channel.send(error="NameError")
                continue
            args = decode_input(case.get("args", []), np, torch)
            kwargs = decode_input(case.get("kwargs", {}), np, torch)
            returns, grads, attributes, error, where = [], [], [], None, None
            try:
                returns, grads, attributes = call_case(fn, args, kwargs, case, torch)
            except BaseException as exc:  # hidden inputs: say only the exception's type and line
                error = _error_text(exc, with_message=False)
                where = _where(exc, with_text=False, answers=answers)
            finally:
                sys.stdout, sys.stderr = real_stdout, real_stderr
            try:
                channel.restore_builtins()
                encode.count = 0
                payload = {
                    "returns": [encode(r) for r in returns],
                    "after": [encode(args[j]) for j in case.get("report", [])],
                    "grads": [encode(g) for g in grads],
                    "attributes": [encode(a) for a in attributes],
                }
            except BaseException as exc:
                payload = {"returns": [], "after": [], "encode_error": type(exc).__name__[:100]}
            channel.send(error=error, where=where, **payload)
        _restore(namespace, saved)
    sys.stdout.flush()


def main() -> None:
    global RESULT_FD
    RESULT_FD = int(sys.argv[1]) if len(sys.argv) > 1 else RESULT_FD
    # Writes past the file-size limit then fail with EFBIG instead of killing the process
    # (bubblewrap resets the signal dispositions the grader set).
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    setup = json.loads(sys.stdin.readline())
    _drop_privileges(setup.get("uid"))
    _prctl(PR_SET_DUMPABLE, 0)  # the runner (same uid) cannot ptrace us or open /proc/<pid>/fd
    # The grader left the hard file-size limit above the soft one for this copy of the
    # submission folder (its files may be larger than what student code may write).
    _, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (hard, hard))
    _copy_submission(setup.get("submission"), setup["workdir"])
    if setup.get("fonts") and setup.get("mplconfig"):  # matplotlib's font list, built by the grader
        for name in os.listdir(setup["fonts"]):
            shutil.copy(os.path.join(setup["fonts"], name), setup["mplconfig"])
    limit = int(setup.get("file_bytes", hard))
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    courier(setup, sys.stdin)


if __name__ == "__main__":
    main()
