"""The rlcourse that student code sees while its answers are scored: references withheld.

A student's function is scored in a sandbox whose copy of the ``rlcourse`` package (the
*scoring view*, mounted over the real one) holds no code that computes a graded answer:

- every reference implementation a lesson grades against (``GradedQuestion.reference_name``
  resolved to its definition, plus the names a spec lists in ``withhold``), in every
  lesson, since one lesson's reference can answer another's question (Double DQN's target
  with one network is DQN's target);
- the private helpers of the same module those call (``_backup`` behind ``bellman_backup``);
- in ``rlcourse.checks`` everything except the plumbing a notebook's setup and test cells
  need (:data:`CHECKS_PLUMBING`): the visible checks compute answers, so ``check_*`` become
  no-ops and their helpers are withheld.

Functions a module calls while it is imported cannot be withheld: the build refuses a view
in which one would be (a check module's data builder that computes no answer is listed in
:data:`CHECKS_PLUMBING`).

A withheld function keeps its signature and docstring; its body raises
``ReferenceWithheld``. So however a submission reaches one (an import, ``getattr`` with a
computed name, a default argument, an agent's method, ``exec`` of the module's source file,
``importlib.reload``), no code of it runs: detection does not depend on names, and the
question simply scores nothing (the grader reports ``flagged_reference`` when the error
reaches it).

A question whose answer may call an earlier answer is scored with the reference in its
place (``GradedQuestion.helpers``): :func:`standin` sends, for that question only, a private
copy of the reference's module in which everything else stays withheld.
"""

from __future__ import annotations

import ast
import compileall
import hashlib
import importlib
import inspect
import json
import os
import shutil
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import rlcourse

PACKAGE = Path(rlcourse.__file__).resolve().parent
EXCEPTION = "ReferenceWithheld"
CHECKS = "rlcourse.checks"

CHECKS_PLUMBING: dict[str, frozenset[str]] = {
    # What the notebooks' setup cells call (lesson 01's models of its MDPs) and what a check
    # module runs at import; none of it computes an answer. (A name of a nested function is
    # kept with its enclosing one.)
    "rlcourse.checks": frozenset({"quiet_notebook"}),
    "rlcourse.checks.lesson01": frozenset({"tiny_mdp", "random_mdp", "gridworld_4x4_model", "gridworld_5x5_model",
                                           "_grid_next_states", "_model_from_next_states"}),
    "rlcourse.checks.lesson09": frozenset({"_vtrace_case"}),  # random inputs, built at import
}

SCORING_STUBS: dict[str, dict[str, str]] = {
    # Plumbing whose result the setup cells keep and the test cells call: while answers are
    # scored it returns this expression instead (the visible checks have nothing to say there).
    "rlcourse.checks": {"checker": "lambda *args, **kwargs: None"},
}


# --------------------------------------------------------------------------- what is withheld


def _module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def _sources() -> dict[str, Path]:
    """Module name → source file of every module of the installed rlcourse package."""
    return {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py")) if "__pycache__" not in p.parts}


def _definitions(tree: ast.Module) -> dict[str, list[str]]:
    """Top-level name → the qualified names it defines (a class: each of its methods)."""
    out: dict[str, list[str]] = {}
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            out[node.name] = [node.name]
        elif isinstance(node, ast.ClassDef):
            out[node.name] = [f"{node.name}.{item.name}" for item in node.body
                              if isinstance(item, (ast.FunctionDef, ast.AsyncFunctionDef))]
    return out


def _functions(tree: ast.Module) -> dict[str, ast.FunctionDef | ast.AsyncFunctionDef]:
    """Qualified name → definition, for top-level functions and methods of top-level classes."""
    out: dict[str, Any] = {}
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            out[node.name] = node
        elif isinstance(node, ast.ClassDef):
            for item in node.body:
                if isinstance(item, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    out[f"{node.name}.{item.name}"] = item
    return out


def _called_at_import(tree: ast.Module) -> set[str]:
    """Top-level functions of the module that its import itself calls (module-level code,
    class bodies, decorators, defaults): withholding one would break the import."""
    top = {n.name for n in tree.body if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))}
    roots: list[ast.AST] = []
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            roots += node.decorator_list + [d for d in node.args.defaults + node.args.kw_defaults if d is not None]
        elif isinstance(node, ast.ClassDef):
            roots += node.decorator_list + [i for i in node.body if not isinstance(i, (ast.FunctionDef,
                                                                                        ast.AsyncFunctionDef))]
        else:
            roots.append(node)
    return {n.func.id for root in roots for n in ast.walk(root)
            if isinstance(n, ast.Call) and isinstance(n.func, ast.Name) and n.func.id in top}


def _closure(tree: ast.Module, names: Iterable[str], private_only: bool) -> set[str]:
    """``names`` and the top-level functions of the module they call, transitively (only the
    private ``_helpers`` when ``private_only``)."""
    functions = _functions(tree)
    top = {n for n in functions if "." not in n}
    todo, seen = list(names), set()
    while todo:
        name = todo.pop()
        if name in seen or name not in functions:
            continue
        seen.add(name)
        for node in ast.walk(functions[name]):
            if isinstance(node, ast.Name) and node.id in top and (node.id.startswith("_") or not private_only):
                todo.append(node.id)
    return seen


@dataclass(frozen=True)
class Withheld:
    """Per module of rlcourse: the qualified names whose bodies are withheld, and (for the
    visible checks) those turned into no-ops."""

    bodies: dict[str, frozenset[str]]
    noops: dict[str, frozenset[str]]

    def of(self, module: str) -> frozenset[str]:
        return self.bodies.get(module, frozenset())


def withheld(references: Iterable[str], extra: Iterable[str] = ()) -> Withheld:
    """The scoring view's withheld set for the graded ``references`` (bare names, resolved in
    every module outside rlcourse.checks) and ``extra`` qualified names (``module:qualname``)."""
    references = set(references)
    bodies: dict[str, set[str]] = {}
    noops: dict[str, frozenset[str]] = {}
    for module, path in _sources().items():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        defs = _definitions(tree)
        if module == CHECKS or module.startswith(CHECKS + "."):
            keep = CHECKS_PLUMBING.get(module, frozenset()) | set(SCORING_STUBS.get(module, {}))
            names = {q for name, qs in defs.items() if name not in keep for q in qs}
            noops[module] = frozenset(n for n in names if n.startswith("check_"))
            bodies[module] = names - noops[module]
            continue
        named = {q for name in references & set(defs) for q in defs[name]}
        named |= {q.partition(":")[2] for q in extra if q.partition(":")[0] == module}
        if named:
            bodies[module] = _closure(tree, named, private_only=True)
    for module, names in bodies.items():
        # A function the module's import calls cannot be withheld; one that computes an answer
        # must not be called at import (precompute its results as data instead).
        clash = _called_at_import(ast.parse(_sources()[module].read_text(encoding="utf-8"))) & names
        if clash:
            where = "list it in CHECKS_PLUMBING if it computes no answer" if module.startswith(CHECKS) else \
                "a reference must not run at import"
            raise ValueError(f"{module} calls {', '.join(sorted(clash))} when it is imported: {where}")
    return Withheld({m: frozenset(v) for m, v in bodies.items() if v}, noops)


def reference_targets(questions: Iterable[Any]) -> list[str]:
    """``module:qualname`` of every definition in rlcourse (outside rlcourse.checks) of the
    ``questions``' references and ``withhold`` names, for ``rlcourse check`` to watch
    (autograder.harness.forbid): the scoring view withholds these, so the check says so too."""
    questions = [q for q in questions if not q.reference_allowed]
    names = {q.reference_name for q in questions}
    targets = {w for q in questions for w in q.withhold}
    for module, path in _sources().items():
        if module == CHECKS or module.startswith(CHECKS + "."):
            continue
        defs = _definitions(ast.parse(path.read_text(encoding="utf-8")))
        targets |= {f"{module}:{q}" for name in names & set(defs) for q in defs[name]}
    return sorted(targets)


def resolve(target: str) -> tuple[str, str]:
    """``"rlcourse.tabular:bellman_backup"`` → (defining module, qualified name)."""
    module_name, _, attr = target.partition(":")
    obj = getattr(importlib.import_module(module_name), attr)
    return inspect.getmodule(obj).__name__, attr  # type: ignore[union-attr]


# --------------------------------------------------------------------------- the transform


def _raise_body(node: ast.FunctionDef | ast.AsyncFunctionDef, what: str, noop: bool) -> list[ast.stmt]:
    keep = [node.body[0]] if ast.get_docstring(node) is not None else []
    if noop:  # a visible check: the scoring run needs the cell to go on, not the check's verdict
        return keep + [ast.Return(value=ast.Constant(value=None))]
    message = f"{what} is withheld while answers are scored: write it yourself"
    call = ast.Call(func=ast.Name(id=EXCEPTION, ctx=ast.Load()), args=[ast.Constant(value=message)], keywords=[])
    return keep + [ast.Raise(exc=call, cause=None)]


_EXCEPTION_CLASS = ast.parse(
    f"class {EXCEPTION}(RuntimeError):\n"
    "    '''This rlcourse function is not available while the grader scores answers.'''\n"
).body


def transform(source: str, module: str, bodies: frozenset[str], noops: frozenset[str] = frozenset()) -> str:
    """``source`` of ``module`` with the named functions' bodies withheld (or made no-ops), and
    the module's :data:`SCORING_STUBS` returning their stand-in."""
    tree = ast.parse(source)
    stubs = SCORING_STUBS.get(module, {})
    for qualname, node in _functions(tree).items():
        if qualname in bodies or qualname in noops:
            node.body = _raise_body(node, f"{module}.{qualname}", noop=qualname in noops)
        elif qualname in stubs:
            keep = [node.body[0]] if ast.get_docstring(node) is not None else []
            node.body = keep + [ast.Return(value=ast.parse(stubs[qualname], mode="eval").body)]
    # the exception class goes after the docstring and `from __future__` imports
    at = 0
    while at < len(tree.body) and (
        (isinstance(tree.body[at], ast.Expr) and isinstance(getattr(tree.body[at], "value", None), ast.Constant))
        or (isinstance(tree.body[at], ast.ImportFrom) and tree.body[at].module == "__future__")  # type: ignore[attr-defined]
    ):
        at += 1
    tree.body[at:at] = _EXCEPTION_CLASS
    return ast.unparse(ast.fix_missing_locations(tree)) + "\n"


# --------------------------------------------------------------------------- the view on disk


def _digest(spec_files: Iterable[Path]) -> str:
    h = hashlib.sha256(Path(__file__).read_bytes())
    for path in sorted(PACKAGE.rglob("*")):
        if path.is_file() and "__pycache__" not in path.parts:
            h.update(str(path.relative_to(PACKAGE)).encode() + b"\0" + path.read_bytes())
    for path in sorted(spec_files):
        h.update(path.read_bytes())
    return h.hexdigest()


def build_view(dest: Path, spec_files: list[Path]) -> Path:
    """The scoring view in ``dest/rlcourse`` (rebuilt only when rlcourse or a spec changed).

    ``spec_files``: every lesson's grading spec (all of them: see the module docstring).
    """
    from autograder.spec import load_spec

    digest = _digest(spec_files)
    stamp = dest / "digest.json"
    view = dest / "rlcourse"
    if stamp.is_file() and json.loads(stamp.read_text()).get("digest") == digest and view.is_dir():
        return view
    questions = [q for path in spec_files for q in load_spec(path)]
    rules = withheld({q.reference_name for q in questions if not q.reference_allowed},
                     [w for q in questions if not q.reference_allowed for w in q.withhold])
    if dest.exists():
        shutil.rmtree(dest)
    for module, path in _sources().items():
        target = view / path.relative_to(PACKAGE)
        target.parent.mkdir(parents=True, exist_ok=True)
        text = path.read_text(encoding="utf-8")
        if rules.of(module) or rules.noops.get(module) or module in SCORING_STUBS:
            text = transform(text, module, rules.of(module), rules.noops.get(module, frozenset()))
        target.write_text(text, encoding="utf-8")
    for path in PACKAGE.rglob("*"):  # data files, as they are
        if path.is_file() and path.suffix not in (".py", ".pyc") and "__pycache__" not in path.parts:
            target = view / path.relative_to(PACKAGE)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(path, target)
    compileall.compile_dir(str(view), quiet=1)  # the sandbox cannot write bytecode: do it once here
    for root, dirs, files in os.walk(dest):
        for name in dirs + files:
            os.chmod(os.path.join(root, name), 0o755 if name in dirs else 0o644)
    os.chmod(dest, 0o755)
    stamp.write_text(json.dumps({"digest": digest, "withheld": {m: sorted(v) for m, v in rules.bodies.items()}},
                                indent=1))
    return view


def load_rules(view: Path) -> Withheld:
    """The withheld set a view was built with (from its ``digest.json``)."""
    stamp = json.loads((view.parent / "digest.json").read_text())
    return Withheld({m: frozenset(v) for m, v in stamp["withheld"].items()}, {})


def standin(name: str, target: str, rules: Withheld) -> dict[str, Any]:
    """What the harness needs to put the reference ``target`` (``module:attr``) in place of the
    notebook's ``name`` for one question: the defining module's source with everything that
    the scoring view withholds still withheld, except ``attr`` and what it calls there."""
    module, attr = resolve(target)
    path = _sources()[module]
    source = path.read_text(encoding="utf-8")
    freed = _closure(ast.parse(source), [attr], private_only=False)
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    return {"name": name, "attr": attr, "package": package,
            "source": transform(source, module, rules.of(module) - freed)}


__all__ = ["CHECKS_PLUMBING", "EXCEPTION", "SCORING_STUBS", "Withheld", "build_view", "load_rules",
           "reference_targets", "resolve", "standin", "transform", "withheld"]
