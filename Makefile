# baarda: two commands on a fresh machine — `make run` and `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
# two stamps: the runtime dependencies (`make run`), then the dev extra on top (`make test`)
RUN_STAMP := $(VENV)/.installed-run
DEV_STAMP := $(VENV)/.installed-dev
HOST   ?= 127.0.0.1
PORT   ?= 8000
# Debian's Chromium, for the end-to-end browser test (the only system package baarda needs)
CHROMIUM ?= /usr/bin/chromium
SUDO   := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

.PHONY: run test test-fast lint bench clean venv venv-run

venv: $(DEV_STAMP)
venv-run: $(RUN_STAMP)

# runtime only; then compile the sparse solver's numba kernels into numba's cache, so the first
# sparse network a fresh service answers does not wait for the compiler (app/warmup.py)
$(RUN_STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c constraints.txt -e .
	$(BIN)/python -m app.warmup
	touch $(RUN_STAMP)

$(DEV_STAMP): $(RUN_STAMP)
	$(BIN)/python -m pip install --quiet -c constraints.txt -e '.[dev]'
	touch $(DEV_STAMP)

# uvicorn's serving processes (default: one per core); each starts a pool of computation
# workers that share the cores with the others' (BAARDA_WORKERS, default cores / WORKERS,
# app/settings.py), one BLAS thread each (BAARDA_BLAS_THREADS)
WORKERS ?= $(shell nproc 2>/dev/null || echo 1)

# uvloop and httptools: uvicorn's compiled event loop and HTTP parser (runtime dependencies)
run: $(RUN_STAMP)
	WEB_CONCURRENCY=$(WORKERS) $(BIN)/uvicorn app.main:app --host $(HOST) --port $(PORT) \
		--workers $(WORKERS) --loop uvloop --http httptools

$(CHROMIUM):
	$(SUDO) apt-get update -q
	DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -q --no-install-recommends chromium

# everything (CI's command): lint, then every test, slow and browser ones included
test: $(DEV_STAMP) $(CHROMIUM)
	$(BIN)/ruff check app engine schemas tests bench baarda
	BAARDA_CHROMIUM=$(CHROMIUM) $(BIN)/python -m pytest

# the development lane (about a minute on 2 cores, spread over them by pytest-xdist): no Monte
# Carlo calibrations, fuzzing, docs snapshots, library comparisons, worker pools, no browser
test-fast: $(DEV_STAMP)
	$(BIN)/python -m pytest -m "not slow and not browser" -n auto

lint: $(DEV_STAMP)
	$(BIN)/ruff check app engine schemas tests bench baarda

bench: $(DEV_STAMP)
	$(BIN)/python bench/run_all.py

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info

# the long fuzz run: schemathesis against a live server, ≥ 20,000 requests, 0 server errors
.PHONY: fuzz
fuzz: $(DEV_STAMP)
	$(BIN)/python bench/fuzz_openapi.py --requests 20000
