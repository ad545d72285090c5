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

# Until the mission pipeline exists: plan, smooth and time a route across the demo substation yard.
demo: $(VENV)/.base
	mkdir -p out
	$(VENV)/bin/patrol route configs/sites/demo/map.yaml --from 4.0,4.0 --to 112.0,74.0 \
		--radius 0.4 --algorithm improved --smooth --png out/demo-route.png --speed-png out/demo-speed.png

test: $(VENV)/.test
	$(PY) -m pytest -q

bench: $(VENV)/.bench
	$(PY) tools/bench_search.py

clean:
	rm -rf $(VENV) out
