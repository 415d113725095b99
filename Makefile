# rinkflow — two commands on a fresh machine: `make demo` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-$(shell cat pyproject.toml Makefile | sha1sum | cut -c1-12)

export PREFECT_SERVER_ANALYTICS_ENABLED := false
export DO_NOT_TRACK := 1

.PHONY: install demo test lint typecheck bench clean

install: $(STAMP)

$(STAMP): pyproject.toml Makefile
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	# torch first, pinned exactly: a loose spec pulls a multi-GB CUDA build
	$(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	# HOTA (TrackEval) and the SORT/ByteTrack baselines: --no-deps, since they declare the GUI
	# opencv-python, which would replace opencv-python-headless (TRAPS.md)
	$(BIN)/python -m pip install --quiet --no-deps trackeval==1.3.0 trackers==2.6.1 supervision==0.31.3 pydeprecate==0.14.0 defusedxml==0.7.1
	@rm -f $(VENV)/.installed-*
	@touch $@

demo: install
	$(BIN)/rinkflow demo

test: install
	$(BIN)/python -m pytest -q

lint: install
	$(BIN)/ruff check .
	$(BIN)/mypy

bench: install
	$(BIN)/rinkflow bench all

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
