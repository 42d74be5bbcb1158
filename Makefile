# exo-lbd: `make repro` runs the whole pipeline, `make test` runs every test.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-$(shell cat pyproject.toml | sha256sum | cut -c1-12)

export DVC_NO_ANALYTICS := 1
export PYTHONHASHSEED := 0

.PHONY: setup repro test test-fast bench look lint format clean-venv worlds

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	@if [ -n "$$CI" ]; then $(VENV)/bin/rerun analytics disable >/dev/null 2>&1 || true; fi
	@rm -f $(VENV)/.installed-*
	@touch $(STAMP)

setup: $(STAMP)

repro: setup
	PATH="$(CURDIR)/$(VENV)/bin:$$PATH" $(VENV)/bin/dvc repro

test: setup
	$(PY) -m pytest -n 2 --dist loadgroup

test-fast: setup
	$(PY) -m pytest -n 2 --dist loadgroup -m "not e2e"

bench: repro
	$(PY) -m benchmarks

# Screenshots of each reports/rerun/<stage>.rrd as the web viewer opens it (Debian: chromium).
look: setup
	$(PY) tools/look.py

lint: setup
	$(VENV)/bin/ruff check pipeline tests benchmarks tools

format: setup
	$(VENV)/bin/ruff format pipeline tests benchmarks tools

clean-venv:
	rm -rf $(VENV)

# The simulated worlds of worlds.yaml as DVC experiments, compared in reports/worlds.md.
worlds: setup
	PATH="$(CURDIR)/$(VENV)/bin:$$PATH" $(PY) -m pipeline worlds --jobs $${WORLDS_JOBS:-1}
