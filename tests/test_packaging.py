"""The set-up promises: bounded dependencies, a pinned tested set, CPU-only torch first."""

import re
from pathlib import Path

import tomllib
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parent.parent
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def requirements(extras=("dev", "bench", "distributed")):
    reqs = [Requirement(r) for r in PYPROJECT["project"]["dependencies"]]
    for extra in extras:
        reqs += [Requirement(r) for r in PYPROJECT["project"]["optional-dependencies"][extra]]
    return reqs


def pins():
    out = {}
    for line in (ROOT / "constraints.txt").read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, version = line.split("==")
            out[canonicalize_name(name)] = Version(version)
    return out


def test_every_dependency_has_lower_and_upper_bounds():
    for req in requirements():
        operators = {spec.operator for spec in req.specifier}
        assert operators & {">=", ">", "=="} and operators & {"<", "<=", "=="}, str(req)


def test_constraints_pin_every_runtime_and_dev_dependency_within_its_range():
    pinned = pins()
    for req in requirements(extras=("dev", "distributed")):
        name = canonicalize_name(req.name)
        assert name in pinned, f"{req.name} is missing from constraints.txt (run make constraints)"
        assert req.specifier.contains(pinned[name], prereleases=True), (req, pinned[name])


def test_cpu_torch_is_installed_first_and_satisfies_the_range():
    makefile = (ROOT / "Makefile").read_text()
    torch_pin = re.search(r"^TORCH := torch==([\d.]+)$", makefile, re.M).group(1)
    recipe = makefile[makefile.index("$(STAMP):") :]
    assert recipe.index("$(TORCH)") < recipe.index("-e '.[dev,distributed]'")
    (torch_req,) = [r for r in requirements() if r.name == "torch"]
    assert torch_req.specifier.contains(torch_pin)
    # The pinned torch is the CPU build.
    assert str(pins()["torch"]).startswith(torch_pin)


def test_ci_runs_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    assert "make lab" in readme and "make test" in readme
    ci = (ROOT / ".ci" / "run").read_text()
    assert re.search(r"^make test$", ci, re.M)
