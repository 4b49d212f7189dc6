# mts-eval: every command a user or CI needs, run from the repo root.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: test lint bench install clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest

lint: $(STAMP)
	$(BIN)/ruff check mts_eval tests
	$(BIN)/ruff format --check mts_eval tests

bench: $(STAMP)
	$(BIN)/python -m mts_eval.bench --out reports/bench.json

clean:
	rm -rf $(VENV) build *.egg-info
