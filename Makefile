# Two commands do all set-up on a fresh machine: `make run` (the app and what it needs) and `make test` (adds the
# test tools and Debian's chromium, then lint + type check + the whole suite: the one command CI runs).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
TEST_STAMP := $(VENV)/.installed-test
# small dense linear algebra: one BLAS thread per process is several times faster on 2 cores
export OPENBLAS_NUM_THREADS ?= 1
export OMP_NUM_THREADS ?= 1

.PHONY: install install-test run test lint typecheck bench browser screenshots clean

# the app's own dependencies only (no pytest, ruff, mypy, playwright)
$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e .
	touch $(STAMP)

$(TEST_STAMP): $(STAMP)
	$(PY) -m pip install -q -e '.[test]'
	touch $(TEST_STAMP)

install: $(STAMP)

install-test: $(TEST_STAMP)

# Debian's chromium for the Playwright end-to-end tests (no browser download).
browser:
	@command -v chromium >/dev/null 2>&1 || { apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium; }

lint: install-test
	$(VENV)/bin/ruff check robocal robocal_plots drivers sessions app tests benchmarks
	$(VENV)/bin/mypy robocal robocal_plots

# the suite on TEST_WORKERS processes (pytest-xdist), one file per worker at a time, longest files first
# (tests/conftest.py). Three on this 2-core machine: the browser walks and the CLI/pty tests wait on other processes
# much of the time, so a third worker fills the idle CPU (measured 2026-12-15: pytest 237 s on 2 workers, 191 s on
# 3, 205 s on 4, which also timed out a pty fault test once)
TEST_WORKERS ?= 3
test: install-test browser lint
	$(PY) -m pytest -q -p no:cacheprovider -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder

# The wizard on 127.0.0.1: the first free port from 8501 on, or `make run PORT=8600`; the URL is printed.
run: install
	$(PY) -m app.launch $(if $(PORT),--server.port $(PORT))

# Refresh docs/screenshots/*.png from the browser walk (make test takes no screenshots, except of a failing step).
screenshots: install-test browser
	ROBOCAL_SCREENSHOTS=$(CURDIR)/docs/screenshots $(PY) -m pytest tests/e2e -q -p no:cacheprovider

bench: install-test browser
	$(PY) benchmarks/run_all.py

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
