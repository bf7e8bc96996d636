# nite: the front door. `make test` and `make report` set everything up on a fresh machine.
PYTHON  ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed-stamp
JOBS    ?= $(shell nproc 2>/dev/null || echo 2)

NOTEBOOKS := $(sort $(basename $(notdir $(wildcard notebooks/[0-9]*.ipynb))))
EXECUTED  := $(NOTEBOOKS:%=build/executed/%.ipynb)
NITE_SRC  := $(wildcard nite/*.py nite/pipeline/*.py)
TEMPLATE  := $(wildcard nite/pipeline/templates/nite_report/*)
REFERENCE := $(wildcard data/reference/*.json)

.PHONY: help install test test-oldest bench lint clean report check accept section lab course chromium FORCE

help:
	@echo "make report   - run the notebooks that changed (in parallel), write reports/report.html and .pdf"
	@echo "make check    - compare reports/results with data/reference; non-zero on drift"
	@echo "make accept   - re-lock the 'regression' references to the recorded results"
	@echo "make section NB=03_theorem PARAMS=\"sigma=0.06 d=0.5\" - one notebook with other parameters"
	@echo "make lab      - JupyterLab on the notebooks, with the project's kernel"
	@echo "make test     - the test suite (executes every notebook in quick mode)"
	@echo "make bench    - benchmarks, written to reports/bench.json"
	@echo "make lint | make clean"

# The environment: re-made only when pyproject.toml changes; idempotent.
$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[notebooks,dev]'
	@touch $(STAMP)

install: $(STAMP)

# Chromium prints the PDF; Debian's package, installed when missing (needs root).
chromium:
	@command -v chromium >/dev/null 2>&1 || { \
	  if [ "$$(id -u)" = 0 ]; then \
	    echo "installing Debian's chromium (for the PDF report)"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends chromium >/dev/null; \
	  else echo "make: chromium is needed for the PDF: sudo apt-get install chromium" >&2; exit 1; fi; }

test: $(STAMP) chromium
	$(BIN)/python -m pytest

bench: $(STAMP)
	$(BIN)/python benchmarks/run.py

lint: $(STAMP)
	$(BIN)/ruff check nite tests benchmarks

# ---- the report ------------------------------------------------------------------------
# Each notebook's parameters live in build/params/NB.txt, rewritten only when they change
# (default: none), so a notebook re-executes exactly when its notebook, the nite sources,
# its reference data or its parameters changed.
build/params/%.txt: FORCE | $(STAMP)
	@$(BIN)/python -m nite.pipeline.build params $* "$(PARAMS_$*)"

.SECONDEXPANSION:
build/executed/%.ipynb: notebooks/%.ipynb build/params/%.txt $$(wildcard data/reference/$$*.json) $(NITE_SRC) $(STAMP)
	@$(BIN)/python -m nite.pipeline.build execute $*

reports/report.html: $(EXECUTED) $(REFERENCE) $(TEMPLATE) $(NITE_SRC) | chromium
	@$(BIN)/python -m nite.pipeline.report

report: $(STAMP) chromium
	@$(MAKE) --no-print-directory -j$(JOBS) reports/report.html

check: $(STAMP)
	@$(BIN)/python -m nite.pipeline.reference check

accept: $(STAMP)
	@$(BIN)/python -m nite.pipeline.reference accept

section: $(STAMP) chromium
	@test -n "$(NB)" || { echo "make section: give NB=<notebook>, one of: $(NOTEBOOKS)" >&2; exit 2; }
	@test -f notebooks/$(NB).ipynb || { echo "make section: no notebook $(NB); one of: $(NOTEBOOKS)" >&2; exit 2; }
	@$(MAKE) --no-print-directory -j$(JOBS) reports/report.html PARAMS_$(NB)="$(PARAMS)"
	@echo "section $(NB) ran with: $(PARAMS) (its checks show n/a; plain 'make report' restores the defaults)"

# the course kit: student notebooks (solutions removed), instructor pages, a session plan
course: $(STAMP)
	@$(BIN)/python -m nite.pipeline.course

# the library tests on the oldest versions pyproject declares, in a separate environment
test-oldest:
	@bash .ci/test-oldest

lab: $(STAMP)
	@$(BIN)/python -c "from nite.pipeline.build import ensure_kernel; ensure_kernel()"
	JUPYTER_PATH=$(CURDIR)/build/jupyter $(BIN)/jupyter lab notebooks/ $(if $(filter 0,$(shell id -u)),--allow-root)

clean:
	rm -rf build .pytest_cache .ruff_cache reports/figures reports/results
	find . -name __pycache__ -not -path './$(VENV)/*' -prune -exec rm -rf {} +

FORCE:

# parameter files are state, not intermediates: keep them
.SECONDARY: $(NOTEBOOKS:%=build/params/%.txt)
