# The two documented targets are `make lab` and `make test`; everything else supports them.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
# pip honours PIP_CONSTRAINT; the tested set of versions lives in constraints.txt.
PIP := $(PY) -m pip --disable-pip-version-check
# CPU-only torch, installed first so that no dependency can pull a CUDA build: a wheel that
# pip finds without any index (a configured wheelhouse, find-links) when there is one, else
# PyTorch's own CPU wheel index. Either way --no-deps: its dependencies come with the package.
TORCH := torch==2.13.0
TORCH_CPU_INDEX ?= https://download.pytorch.org/whl/cpu
# Who needs what (pyproject.toml): students the course, make test everything it tests.
LAB_EXTRAS := course
TEST_EXTRAS := course,grade,dev,ray,tensorboard
# Two workers (pytest-xdist): on 2 cores the suite took 6.5 min instead of 9 when last measured both ways.
# loadgroup keeps the tests that share one grading run (xdist_group) on one worker, so it runs once.
PYTEST_ARGS ?= -n 2 --dist loadgroup
# Jupyter refuses to start as root unless told; containers and CI machines often are root.
LAB_ARGS ?= $(if $(filter 0,$(shell id -u)),--allow-root,)
# The students' JupyterLab: nbgrader's instructor tools (create assignment, formgrader, course
# and assignment lists) and JupyterLab's news prompt are off there; Validate stays.
STUDENT_CONFIG := $(VENV)/student-jupyter
STUDENT_OFF_LAB := @jupyter/nbgrader:formgrader @jupyter/nbgrader:create-assignment @jupyter/nbgrader:course-list \
	@jupyter/nbgrader:assignment-list @jupyter/nbgrader:menu @jupyterlab/apputils-extension:announcements
STUDENT_OFF_SERVER := nbgrader.server_extensions.formgrader nbgrader.server_extensions.course_list \
	nbgrader.server_extensions.assignment_list

.PHONY: lab test instructor-lab venv-lab venv-test torch-cpu student-config release constraints bench lint clean

$(PY):
	$(PYTHON) -m venv $(VENV)

torch-cpu: $(PY)
	$(PIP) install --no-index --no-deps $(TORCH) || $(PIP) install --no-deps --index-url $(TORCH_CPU_INDEX) $(TORCH)

$(VENV)/.installed-lab: pyproject.toml constraints.txt | $(PY)
	$(MAKE) torch-cpu
	$(PIP) install -c constraints.txt -e '.[$(LAB_EXTRAS)]'
	$(MAKE) student-config
	touch $@

student-config:
	rm -rf $(STUDENT_CONFIG)
	JUPYTER_CONFIG_DIR=$(STUDENT_CONFIG) $(VENV)/bin/jupyter labextension disable --level=user $(STUDENT_OFF_LAB)
	JUPYTER_CONFIG_DIR=$(STUDENT_CONFIG) $(VENV)/bin/jupyter labextension lock --level=user $(STUDENT_OFF_LAB)
	$(PY) -c "import json, sys; json.dump({'ServerApp': {'jpserver_extensions': dict.fromkeys(sys.argv[2:], False)}}, \
	  open(sys.argv[1], 'w'), indent=1)" $(STUDENT_CONFIG)/jupyter_server_config.json $(STUDENT_OFF_SERVER)

$(VENV)/.installed-test: pyproject.toml constraints.txt | $(PY)
	$(MAKE) torch-cpu
	$(PIP) install -c constraints.txt -e '.[$(TEST_EXTRAS)]'
	touch $@

venv-lab: $(VENV)/.installed-lab
venv-test: $(VENV)/.installed-test

lab: venv-lab
	JUPYTER_CONFIG_DIR=$(STUDENT_CONFIG) $(VENV)/bin/jupyter lab --ServerApp.root_dir=lessons $(LAB_ARGS)

# Instructors: every nbgrader tool, on the whole course (solutions/, lessons/, results).
instructor-lab: venv-test
	$(VENV)/bin/jupyter lab --ServerApp.root_dir=. $(LAB_ARGS)

test: venv-test
	MPLBACKEND=Agg $(PY) -m pytest $(PYTEST_ARGS)

# Benchmarks: `make bench` runs all (hours); `make bench BENCH="tabular pg"` runs those (benchmarks/run.py).
# Regenerate lessons/ from solutions/ (instructors, after editing a source notebook).
release: venv-test
	$(VENV)/bin/rlcourse release

# Refresh the pinned set after changing dependencies (maintainers only).
constraints: venv-test
	{ echo '# The tested set of versions (pip freeze after `make venv-test`); refresh with `make constraints`.'; \
	  $(PIP) freeze --exclude-editable | grep -v '^rlcourse' | sed 's/^torch==\([0-9.]*\)+.*/torch==\1/'; } > constraints.txt

bench: venv-test
	$(PIP) install -c constraints.txt -e '.[bench]'
	$(PY) -m benchmarks.run $(BENCH)

lint: venv-test
	$(VENV)/bin/ruff check rlcourse tests autograder benchmarks

clean:
	rm -rf $(VENV) build *.egg-info
