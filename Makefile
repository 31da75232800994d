# Quick start: `make demo` and `make test`. Both set up .venv on first use.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
PYTEST_ARGS ?=

.PHONY: demo test install firmware browser experiments notebooks bench docs clean

SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

install: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,bench,study,viewer,plant,recovery]'
	touch $(STAMP)

## Run the main experiment(s); results and figures land in results/.
demo: $(STAMP)
	$(PY) -m planner.cli experiment demo

## Build the Arduino firmware and the simavr harness (installs Debian tools when missing).
firmware:
	$(MAKE) -C firmware all

## Debian's chromium for the replay's browser test (installed only when /usr/bin/chromium is missing).
browser:
	@if [ -x /usr/bin/chromium ]; then \
	  echo "browser: /usr/bin/chromium present"; \
	else \
	  echo "browser: installing Debian's chromium"; \
	  $(SUDO) apt-get update && \
	  DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y --no-install-recommends chromium; \
	fi

## The whole test suite (builds the firmware first: the simulated board is tested; chromium renders the replay);
## it runs on every core (pytest-xdist) and reports its 15 slowest tests.
test: $(STAMP) firmware browser
	MPLBACKEND=Agg $(PY) -m pytest -n auto --dist loadfile --durations=15 $(PYTEST_ARGS)

experiments: $(STAMP)
	$(PY) -m planner.cli experiment all

## The notebooks with their outputs: runs the experiments they read into $(NOTEBOOK_RESULTS)/ (full runs; the
## studies' first $(NOTEBOOK_STUDY_LIMIT) and $(NOTEBOOK_SMOOTHING_LIMIT) tasks, resumed when there: the whole
## smoothing study takes over an hour on 2 cores), then executes notebooks/*.ipynb in place.
NOTEBOOK_RESULTS     ?= results
NOTEBOOK_STUDY_LIMIT ?= 64
NOTEBOOK_SMOOTHING_LIMIT ?= 60
NOTEBOOK_EXPERIMENTS := paper_semicircle_column two_obstacles sensing_accuracy compare_smoothing
NOTEBOOK_QUICK       ?=
notebooks: $(STAMP)
	@for e in $(NOTEBOOK_EXPERIMENTS); do \
	  echo "notebooks: experiment $$e"; \
	  MPLBACKEND=Agg $(PY) -m planner.cli experiment $$e $(NOTEBOOK_QUICK) --out $(NOTEBOOK_RESULTS)/$$e || exit 1; \
	done
	$(PY) -m planner.cli study run experiments/studies/n_noise_mode_quick.toml --workers 2 \
	  --limit $(NOTEBOOK_STUDY_LIMIT) --out $(NOTEBOOK_RESULTS)/n_noise_mode_quick --no-progress || \
	  echo "notebooks: some study tasks errored or timed out (notebooks/study.ipynb counts them)"
	$(PY) -m planner.cli study run experiments/studies/smoothing.toml --workers 2 \
	  --limit $(NOTEBOOK_SMOOTHING_LIMIT) --out $(NOTEBOOK_RESULTS)/smoothing --no-progress || \
	  echo "notebooks: some smoothing-study tasks errored or timed out (notebooks/smoothing_study.ipynb counts them)"
	$(PY) notebooks/execute.py --results $(NOTEBOOK_RESULTS) --write

## The measured tables of docs/results.md, from the JSON in $(RESULTS)/ (after make demo; see docs/generate.py).
RESULTS ?= results
docs: $(STAMP)
	$(PY) docs/generate.py --results $(RESULTS)

## The still of the 3D replay in docs/replay.md (after make demo): docs/replay.png
docs/replay.png: $(STAMP) browser
	$(VENV)/bin/planner view results/paper_semicircle_column --screenshot $@ --time 4.6 --size 800 500

bench: $(STAMP)
	$(PY) benchmarks/ik_latency.py

clean:
	rm -rf results .pytest_cache
	-$(MAKE) -C firmware clean
