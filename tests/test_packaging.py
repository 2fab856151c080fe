"""The set-up promises: bounded dependencies, a pinned tested set, CPU-only torch first."""

import re
from pathlib import Path

import tomllib
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parent.parent
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


EXTRAS = ("course", "grade", "ray", "dev", "bench")


def requirements(extras=EXTRAS):
    reqs = [Requirement(r) for r in PYPROJECT["project"]["dependencies"]]
    for extra in extras:
        reqs += [Requirement(r) for r in PYPROJECT["project"]["optional-dependencies"][extra]]
    return [r for r in reqs if canonicalize_name(r.name) != "rlcourse"]  # an extra naming others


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
    for req in requirements(extras=("course", "grade", "ray", "dev")):
        name = canonicalize_name(req.name)
        assert name in pinned, f"{req.name} is missing from constraints.txt (run make constraints)"
        assert req.specifier.contains(pinned[name], prereleases=True), (req, pinned[name])


def test_cpu_torch_is_installed_first_and_satisfies_the_range():
    makefile = (ROOT / "Makefile").read_text()
    torch_pin = re.search(r"^TORCH := torch==([\d.]+)$", makefile, re.M).group(1)
    for stamp, extras in (("$(VENV)/.installed-lab:", "$(LAB_EXTRAS)"), ("$(VENV)/.installed-test:", "$(TEST_EXTRAS)")):
        recipe = makefile[makefile.index(stamp):]
        assert recipe.index("$(MAKE) torch-cpu") < recipe.index(f"-e '.[{extras}]'")
    (torch_req,) = [r for r in requirements() if r.name == "torch"]
    assert torch_req.specifier.contains(torch_pin)
    # pinned without a local label: 2.13.0 is what a CPU wheel (2.13.0+cpu) and PyPI's both satisfy
    assert str(pins()["torch"]) == torch_pin


def _make_torch(tmp_path, local_wheel: bool) -> list[list[str]]:
    """The pip commands `make torch-cpu` issues, with a stand-in pip that finds a CPU wheel
    without an index only when ``local_wheel``."""
    import subprocess
    import sys

    log = tmp_path / "pip.log"
    fake = tmp_path / "fake_pip.py"
    fake.write_text(
        "import json, sys\n"
        f"open({str(log)!r}, 'a').write(json.dumps(sys.argv[1:]) + '\\n')\n"
        f"sys.exit(0 if {local_wheel!r} or '--no-index' not in sys.argv else 1)\n")
    done = subprocess.run(["make", "-s", "torch-cpu", f"PIP={sys.executable} {fake}", f"PY={sys.executable}"],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    import json

    return [json.loads(line) for line in log.read_text().splitlines()]


def test_a_local_cpu_wheel_is_used_without_any_index(tmp_path):
    calls = _make_torch(tmp_path, local_wheel=True)
    assert calls == [["install", "--no-index", "--no-deps", "torch==2.13.0"]]


def test_without_a_local_wheel_pytorchs_cpu_index_is_used(tmp_path):
    calls = _make_torch(tmp_path, local_wheel=False)
    assert calls[0] == ["install", "--no-index", "--no-deps", "torch==2.13.0"]
    assert calls[1] == ["install", "--no-deps", "--index-url", "https://download.pytorch.org/whl/cpu", "torch==2.13.0"]
    assert len(calls) == 2


def test_students_get_no_test_tools_and_no_ray():
    makefile = (ROOT / "Makefile").read_text()
    lab = re.search(r"^LAB_EXTRAS := (.+)$", makefile, re.M).group(1).split(",")
    names = {canonicalize_name(r.name) for r in requirements(extras=lab)}
    assert not names & {"pytest", "ruff", "ray", "pytest-xdist", "playwright", "stable-baselines3"}, names
    assert {"jupyterlab", "nbgrader", "ipywidgets"} <= names


def test_ci_runs_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    assert "make lab" in readme and "make test" in readme
    ci = (ROOT / ".ci" / "run").read_text()
    assert re.search(r"^make test$", ci, re.M)


def test_a_hung_test_fails_instead_of_holding_ci(pytestconfig):
    # pytest-timeout is active in this run (make test installs it) with the project's limit
    assert pytestconfig.pluginmanager.hasplugin("timeout")
    assert 0 < float(pytestconfig.getini("timeout")) <= 900
    assert pytestconfig.getini("timeout_method") == "thread"
