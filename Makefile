# Quick start: `make demo` and `make test`. Both set up .venv on first use.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
PYTEST_ARGS ?=

.PHONY: demo test install firmware experiments bench clean

install: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,bench,study]'
	touch $(STAMP)

## Run the main experiment(s); results and figures land in results/.
demo: $(STAMP)
	$(PY) -m planner.cli experiment demo

## Build the Arduino firmware and the simavr harness (installs Debian tools when missing).
firmware:
	$(MAKE) -C firmware all

## The whole test suite (builds the firmware first: the simulated board is tested).
test: $(STAMP) firmware
	MPLBACKEND=Agg $(PY) -m pytest $(PYTEST_ARGS)

experiments: $(STAMP)
	$(PY) -m planner.cli experiment all

bench: $(STAMP)
	$(PY) benchmarks/ik_latency.py

clean:
	rm -rf results .pytest_cache
	-$(MAKE) -C firmware clean
