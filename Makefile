# Every target bootstraps .venv from nothing; stamps record which extras are installed.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip --disable-pip-version-check -q

.PHONY: demo test bench clean

$(VENV)/.base: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PIP) install -e .
	touch $@

$(VENV)/.test: $(VENV)/.base
	$(PIP) install -e '.[test]'
	touch $@

$(VENV)/.bench: $(VENV)/.base
	$(PIP) install -e '.[bench]'
	touch $@

# The demo patrol (30 inspection points, 2 robots): the mission service and two simulated robots
# on 127.0.0.1 (accelerated 40x), dispatched and followed until both are back; plan + pictures in out/;
# the operator's console beside it on http://127.0.0.1:8080/ (its login printed), up until Ctrl-C.
demo: $(VENV)/.base
	$(VENV)/bin/patrol demo configs/sites/demo/site.yaml --speed 40 --out out --console

# the import contracts of pyproject.toml (the wings' layers, the pure cores, no circles) and the
# size rules (tools/check_sizes.py: modules 600 lines, classes 250, functions 80), then
# the planner's kernels compiled once (tools/warm_kernels.py, on both cores: not six times at once by the
# workers) while the tests are collected once (pytest's rewritten test modules and the project's bytecode
# written then, not compiled again by every worker and every command a test starts: so bytecode is
# written here even where PYTHONDONTWRITEBYTECODE says otherwise), then the suite in six workers on two
# cores (pytest-xdist: each worker its own ports and folders; most network tests wait on simulated robots,
# a worker that is done early takes tests from the others), the 15 slowest tests at the end
test: export PYTHONDONTWRITEBYTECODE =
test: $(VENV)/.test
	$(VENV)/bin/lint-imports --no-cache
	$(PY) tools/check_sizes.py
	$(PY) -m pytest -q --collect-only -p no:xdist >/dev/null & collecting=$$!; $(PY) tools/warm_kernels.py && wait $$collecting
	$(PY) -m pytest -q -n 6 --dist worksteal --durations=15

bench: $(VENV)/.bench
	$(PY) tools/bench_search.py

clean:
	rm -rf $(VENV) out
