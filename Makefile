# nite: the front door. `make test` and `make report` set everything up on a fresh machine.
PYTHON  ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed-stamp
# the exact version and hashes of every package `make install` puts in .venv (from
# pyproject.toml, Python 3.11 on Linux x86_64): what locked the references. `make lock`
# refreshes it after a change to pyproject.toml, `make lock-upgrade` moves every pin to the
# newest release; uv makes it (in a tool environment of its own), plain pip installs it
LOCK    := requirements.lock
LOCK_TOOL := build/lock-tool
JOBS    ?= $(shell nproc 2>/dev/null || echo 2)

# an installed .venv whose Python cannot run here (copied from another user or machine, or
# its base Python removed) is said in one line, not as a shell's "Permission denied"
ifneq ($(wildcard $(STAMP)),)
ifneq ($(filter-out clean help,$(or $(MAKECMDGOALS),help)),)
ifeq ($(shell "$(BIN)/python" -c "" 2>/dev/null && echo ok),)
$(error $(VENV) cannot run here (copied from another user or machine, or its base Python is gone): remove it (rm -rf $(VENV)) and run make again)
endif
endif
endif

NOTEBOOKS := $(sort $(basename $(notdir $(wildcard notebooks/[0-9]*.ipynb))))
# make -jN starts prerequisites in the order listed: the longest last run first, so that the
# slots finish together (the same set of notebooks; sorted when the order cannot be had)
ORDER     := $(shell "$(BIN)/python" -m nite.pipeline.build order 2>/dev/null)
NB_ORDER  := $(if $(filter-out $(NOTEBOOKS),$(ORDER))$(filter-out $(ORDER),$(NOTEBOOKS)),$(NOTEBOOKS),$(ORDER))
EXECUTED  := $(NB_ORDER:%=build/executed/%.ipynb)
# what an executed notebook depends on: the science (nite/*.py, the numba kernel's sources
# among them) and the pipeline modules a notebook imports -- not the reference data, the
# report or its template (editing those re-renders, it never re-executes)
SCIENCE     := $(wildcard nite/*.py)
NB_PIPELINE := $(wildcard $(addprefix nite/pipeline/,__init__.py paths.py parameters.py results.py))
# the report's sources: the pipeline but for the build's step
REPORT_SRC  := $(filter-out $(NB_PIPELINE) nite/pipeline/build.py, \
                 $(wildcard nite/pipeline/*.py nite/pipeline/*/*.py nite/pipeline/*.json \
                            nite/pipeline/templates/*/* nite/pipeline/templates/*))
PARAM_FILES := $(NOTEBOOKS:%=build/params/%.json)
REFERENCE   := $(wildcard data/reference/*.json data/reference/*/*.json)

# What a user types is data. make expands a command-line variable wherever it is referenced
# and when it exports it to a recipe's environment (the default for command-line variables),
# and passes it on to sub-makes: NB and PARAMS are never referenced but through $(value ...)
# (their raw text, unexpanded), never exported under their own names, and not passed on.
unexport NB PARAMS
MAKEOVERRIDES :=

# The exit status is the verdict: 0 every check passes, 1 a check failed or is missing
# (drift), 2 bad input, bad reference data or an error -- the same as the Python commands
# (python -m nite.pipeline.build verdict, python -m nite.pipeline.reference check).
# make itself exits 2 whenever a recipe fails, whatever the recipe's status; in question
# mode (-q) it runs only the recipe lines marked `+` and exits with their status. So when
# every goal is one of these (and no -n, -t or -q was given), make runs in question mode
# and these goals and their prerequisites mark their lines with $(RUN).
VERDICT_GOALS := report section check
ifneq ($(MAKECMDGOALS),)
ifeq ($(filter-out $(VERDICT_GOALS),$(MAKECMDGOALS)),)
ifeq ($(findstring n,$(firstword -$(MAKEFLAGS)))$(findstring t,$(firstword -$(MAKEFLAGS)))$(findstring q,$(firstword -$(MAKEFLAGS))),)
MAKEFLAGS += -q
RUN := +
endif
endif
endif
# the notebooks in parallel, $(JOBS) at a time, unless -j was given
ifneq ($(filter report section,$(MAKECMDGOALS)),)
ifeq ($(filter -j%,$(MAKEFLAGS)),)
MAKEFLAGS += -j$(JOBS)
endif
endif

.PHONY: FORCE help install setup lock lock-upgrade test test-all test-oldest test-latest bench lint clean report check accept accept-quick section lab \
        course chromium sensitivity

help:
	@echo "make report   - run the notebooks that changed (in parallel), write reports/report.html and .pdf"
	@echo "make check    - compare reports/results with data/reference; non-zero on drift"
	@echo "make accept   - re-lock the 'regression' references to the recorded results"
	@echo "make accept-quick - re-lock the quick-mode references (what make test compares)"
	@echo "make sensitivity - measure each regression number's spread under rounding-level changes (minutes)"
	@echo "make section NB=03_theorem PARAMS=\"sigma=0.06 d=0.5\" - one notebook with other parameters"
	@echo "make lab      - JupyterLab on the notebooks (its python3 kernel is the project's venv)"
	@echo "make test     - the fast tests: library, pipeline logic, quick-mode checks (minutes)"
	@echo "make test-all - every test, the slow ones too (notebooks, clusters, browser; what CI runs)"
	@echo "make bench    - benchmarks, written to reports/bench.json"
	@echo "make course   - the course kit: student notebooks, instructor pages, a session plan"
	@echo "make setup    - a student's machine: install, the student notebooks, Lab 1 once in quick mode"
	@echo "make test-oldest - the library tests on the oldest declared versions (own venv)"
	@echo "make test-latest - the library tests on the newest releases, not the lock (own venv)"
	@echo "make install  - (re)create .venv from $(LOCK); make test and make report do it when needed"
	@echo "make lock     - refresh $(LOCK) after editing pyproject.toml (make lock-upgrade: newest of all)"
	@echo "make lint | make clean"

# The environment: the lock's exact versions, each checked against its hashes, then nite
# itself without dependencies; re-made only when pyproject.toml or the lock changes;
# idempotent. A .venv that is a link to another checkout's environment is that checkout's
# to re-install: an editable install from here would point the shared environment at this
# tree.
$(STAMP): pyproject.toml $(LOCK)
	$(RUN)@if [ -L "$(VENV)" ]; then \
	  echo "make: $(VENV) links to a shared environment; not re-installing it from here" \
	       "(run make install in the checkout that owns it)"; exit 0; fi; \
	test -x "$(BIN)/python" || "$(PYTHON)" -m venv "$(VENV)"; \
	set -x; "$(BIN)/python" -m pip install --quiet --require-hashes -r "$(LOCK)" && \
	"$(BIN)/python" -m pip install --quiet --no-deps -e . && touch "$(STAMP)"

install: $(STAMP)

# uv resolves; its own environment under build/, never .venv (nothing installs uv there)
UV_COMPILE = $(LOCK_TOOL)/bin/uv pip compile pyproject.toml --extra notebooks --extra dev \
	--generate-hashes --python-version 3.11 --python-platform x86_64-unknown-linux-gnu \
	--custom-compile-command "make lock" --quiet --output-file $(LOCK)
$(LOCK_TOOL)/bin/uv:
	$(PYTHON) -m venv $(LOCK_TOOL) && $(LOCK_TOOL)/bin/python -m pip install --quiet 'uv>=0.9'

# keeps every pin that still satisfies pyproject.toml (a new or changed dependency moves
# only what it must)
lock: $(LOCK_TOOL)/bin/uv
	$(UV_COMPILE)

lock-upgrade: $(LOCK_TOOL)/bin/uv
	$(UV_COMPILE) --upgrade

# Chromium prints the PDF: Debian's package, installed when missing and run as root;
# otherwise nothing happens here and the report says in one line that it skipped the PDF
# (poppler-utils: pdftotext, with which the tests measure the PDF's layout)
chromium:
	$(RUN)@if [ "$$(id -u)" = 0 ]; then \
	  want=""; command -v chromium >/dev/null 2>&1 || want=" chromium"; \
	  command -v pdftotext >/dev/null 2>&1 || want="$$want poppler-utils"; \
	  if [ -n "$$want" ]; then \
	    echo "installing Debian's$$want (for the PDF report)"; \
	    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $$want >/dev/null; } \
	      || echo "make: could not install$$want; the report will skip the PDF" >&2; \
	  fi; \
	fi

# make test: the library, the pipeline's logic and the quick-mode checks, in minutes;
# make test-all adds the slow tests (every notebook executed, Dask clusters, the browser,
# signals), as CI does
test: $(STAMP) chromium
	"$(BIN)/python" -m pytest -m "not slow"

test-all: $(STAMP) chromium
	"$(BIN)/python" -m pytest

bench: $(STAMP)
	"$(BIN)/python" benchmarks/run.py

lint: $(STAMP)
	"$(BIN)/ruff" check nite tools tests benchmarks

# ---- the report ------------------------------------------------------------------------
# make decides what runs; each recipe is one Python step (nite.pipeline.build's docstring):
#   build/params/*.json   `build params`, every time: checks NB/PARAMS, removes what an
#                         interrupted build left, rewrites a parameter file only when its
#                         content changes (so make re-executes exactly what changed), and
#                         touches it when the notebook's outputs are lost or corrupt
#   build/render.stamp    (the same step) touched when the report's verdict is lost
#   build/executed/NB     `build execute NB`: papermill, staged, promoted when it succeeds
#   reports/report.html   the report step: prints its verdict, exits with it, and records
#                         it in build/verdict.json
#   report, section       `build verdict`: when nothing was rendered, the recorded
#                         verdict (a failure stays a failure until a build makes it pass)
# Each step is exec'd (no shell between make and Python): a SIGTERM make passes on reaches
# the step, which stops its kernels and keeps the last good outputs; SIGINT reaches them
# all. A second build in the same checkout waits at the steps the first one holds.
STEP = "$(BIN)/python" -m nite.pipeline.build

report: $(STAMP) chromium build/render.stamp $(EXECUTED) reports/report.html
	$(RUN)@exec $(STEP) verdict

# NB and PARAMS reach the steps as data: the raw text, in the environment (target-specific
# variables also hold for the prerequisites: the parameter files, the report)
section: export NITE_NB = $(value NB)
section: export NITE_PARAMS = $(value PARAMS)
section: SECTION := --section
section: $(STAMP) chromium build/render.stamp $(EXECUTED) reports/report.html
	$(RUN)@exec $(STEP) verdict --section

$(PARAM_FILES) build/render.stamp &: $(STAMP) FORCE
	$(RUN)@exec $(STEP) params $(SECTION)

build/executed/%.ipynb: notebooks/%.ipynb build/params/%.json $(SCIENCE) $(NB_PIPELINE) $(STAMP)
	$(RUN)@exec $(STEP) execute $*

reports/report.html: $(EXECUTED) build/render.stamp $(REFERENCE) $(REPORT_SRC) $(NB_PIPELINE)
	$(RUN)@exec "$(BIN)/python" -m nite.pipeline.report

FORCE:

check: $(STAMP)
	$(RUN)@"$(BIN)/python" -m nite.pipeline.reference check

accept: $(STAMP)
	@"$(BIN)/python" -m tools.accept

# the spread of every regression number over runs perturbed at the rounding level (BLAS
# core types, numpy/numba dispatch, one-ulp parameter nudges), written beside each value:
# its tolerance then is 10 x that spread. Minutes; never run by make test or CI. A subset:
# .venv/bin/python -m tools.sensitivity 03_theorem 04_guidelines
sensitivity: $(STAMP)
	@"$(BIN)/python" -m tools.sensitivity

# the quick-mode references (what `make test` compares): every notebook in quick mode into
# build/quick, then locked from there
accept-quick: $(STAMP)
	@$(STEP) quick build/quick
	@"$(BIN)/python" -m tools.accept --quick --results build/quick/results

# the course kit: student notebooks (solutions removed), instructor pages with notes, a
# session plan; the labs run two at a time on the standard python3 kernel
course: $(STAMP)
	@"$(BIN)/python" -m nite.course

# a student's machine ready for the class: the environment, the student notebooks in
# reports/course/student, and Lab 1 run once in quick mode; it prints how to open them
setup: $(STAMP)
	@"$(BIN)/python" -m nite.course setup

# the library tests on the oldest versions pyproject declares, in a separate environment
test-oldest:
	@bash .ci/test-oldest

# the library tests on the newest releases (floating: pyproject.toml's ranges, not the
# lock), in a separate environment; tests of bits locked with the lock's versions skip
test-latest:
	@bash .ci/test-latest

lab: $(STAMP)
	"$(BIN)/jupyter" lab notebooks/ $(if $(filter 0,$(shell id -u)),--allow-root)

clean:
	rm -rf build .pytest_cache .ruff_cache reports/figures reports/results reports/report.stale.pdf
	find . -name __pycache__ -not -path './$(VENV)/*' -prune -exec rm -rf {} +

