# The two documented targets are `make lab` and `make test`; everything else supports them.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
# pip honours PIP_CONSTRAINT; the tested set of versions lives in constraints.txt.
PIP := $(PY) -m pip --disable-pip-version-check
STAMP := $(VENV)/.rlcourse-installed
# CPU-only torch, installed explicitly first so no dependency can pull a CUDA build.
TORCH := torch==2.13.0
# Two workers (pytest-xdist): on 2 cores the suite took 6.5 min instead of 9 when last measured both ways.
# loadgroup keeps the tests that share one grading run (xdist_group) on one worker, so it runs once.
PYTEST_ARGS ?= -n 2 --dist loadgroup
# Jupyter refuses to start as root unless told; containers and CI machines often are root.
LAB_ARGS ?= $(if $(filter 0,$(shell id -u)),--allow-root,)

.PHONY: lab test venv release constraints bench lint clean

venv: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install $(TORCH)
	$(PIP) install -c constraints.txt -e '.[dev,distributed]'
	touch $(STAMP)

lab: venv
	$(VENV)/bin/jupyter lab --ServerApp.root_dir=lessons $(LAB_ARGS)

test: venv
	MPLBACKEND=Agg $(PY) -m pytest $(PYTEST_ARGS)

# Benchmarks: `make bench` runs all (hours); `make bench BENCH="tabular pg"` runs those (benchmarks/run.py).
# Regenerate lessons/ from solutions/ (instructors, after editing a source notebook).
release: venv
	$(VENV)/bin/rlcourse release

# Refresh the pinned set after changing dependencies (maintainers only).
constraints: venv
	{ echo '# The tested set of versions (pip freeze after `make venv`); refresh with `make constraints`.'; \
	  $(PIP) freeze --exclude-editable | grep -v '^rlcourse'; } > constraints.txt

bench: venv
	$(PIP) install -c constraints.txt -e '.[bench]'
	$(PY) -m benchmarks.run $(BENCH)

lint: venv
	$(VENV)/bin/ruff check rlcourse tests autograder benchmarks

clean:
	rm -rf $(VENV) build *.egg-info
