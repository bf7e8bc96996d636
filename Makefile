# nite: the front door. `make test` and `make report` set everything up on a fresh machine.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: install test bench lint clean report help

help:
	@echo "make test    - create .venv if needed, run the test suite"
	@echo "make bench   - benchmarks, written to reports/bench.json"
	@echo "make lint    - ruff"
	@echo "make report  - regenerate the paper's figures and the report (issue 3)"
	@echo "make clean   - remove build products and caches (keeps .venv)"

# Re-run only when pyproject.toml changes; idempotent.
$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[notebooks,dev]'
	@touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest

bench: $(STAMP)
	$(BIN)/python benchmarks/run.py

lint: $(STAMP)
	$(BIN)/ruff check nite tests benchmarks

report: $(STAMP)
	@echo "make report: the notebook and report pipeline is not built yet (issue 3)." >&2
	@exit 1

clean:
	rm -rf build .pytest_cache .ruff_cache
	find . -name __pycache__ -not -path './$(VENV)/*' -prune -exec rm -rf {} +
