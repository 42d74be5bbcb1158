# exo-lbd: `make repro` runs the whole pipeline, `make test` runs every test.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-$(shell cat pyproject.toml | sha256sum | cut -c1-12)

export DVC_NO_ANALYTICS := 1
export PYTHONHASHSEED := 0

.PHONY: setup native-deps repro test test-fast bench look docs-pictures lint format clean-venv worlds

# pip byte-compiles on one core (the install took 105 s); installed with --no-compile and then
# compiled on every core it takes 67 s. The bytecode must exist: this machine sets PYTHONDONTWRITEBYTECODE, so without it every
# Python process of the tests compiles torch and dvc again (measured: tests 805 -> 942 s).
# Like pip's own step, it skips files that are not this Python's (torch ships a 3.12-only one).
$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet --no-compile -e '.[dev]'
	-@$(PY) -m compileall -q -j 0 $(VENV)/lib >/dev/null 2>&1
	@if [ -n "$$CI" ]; then $(VENV)/bin/rerun analytics disable >/dev/null 2>&1 || true; fi
	@rm -f $(VENV)/.installed-*
	@touch $(STAMP)

# The planner runtime (controller/, built by export and the tests) needs cmake, a C++17
# compiler and the header-only nlohmann/json; as root on Debian they are installed here.
NATIVE_DEPS := $(shell command -v cmake >/dev/null && command -v g++ >/dev/null && \
	test -f /usr/include/nlohmann/json.hpp && echo ok)

native-deps:
ifneq ($(NATIVE_DEPS),ok)
	@if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	  apt-get update -qq && apt-get install -y -qq cmake g++ nlohmann-json3-dev >/dev/null; \
	else \
	  echo "make: the planner runtime needs cmake, g++ and nlohmann-json3-dev (Debian)"; exit 1; \
	fi
endif

setup: $(STAMP) native-deps

# Refuses first while data/sim/ holds files simulate did not write: dvc repro would delete them.
repro: setup
	$(PY) -m pipeline check-recordings --sim-only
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

# The same pictures into docs/rerun/ with the run they show (docs/rerun/PROVENANCE.json, tested).
docs-pictures: setup
	$(PY) tools/look.py --docs

lint: setup
	$(VENV)/bin/ruff check pipeline tests benchmarks tools

format: setup
	$(VENV)/bin/ruff format pipeline tests benchmarks tools

clean-venv:
	rm -rf $(VENV)

# The simulated worlds of worlds.yaml as DVC experiments, compared in reports/worlds.md.
worlds: setup
	PATH="$(CURDIR)/$(VENV)/bin:$$PATH" $(PY) -m pipeline worlds --jobs $${WORLDS_JOBS:-1}
