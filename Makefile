# Two set-up commands (see README): `make demo` and `make test`.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint typecheck format openapi reproduce clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

## The live demo: the service plus the warehouse-demo reader emulators until Ctrl-C.
demo: $(STAMP)
	$(BIN)/rfidloc demo

## The whole test suite (lint and the type checker included).
test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy
	$(BIN)/pytest -q

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: $(STAMP)
	$(BIN)/mypy

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

## Full reproduction: writes docs/results.md and docs/plots/.
reproduce: $(STAMP)
	$(BIN)/rfidloc reproduce all --json docs/results.json --plots docs/plots --markdown docs/results.md

## Regenerate openapi.yaml from the app (a test fails when they differ).
openapi: $(STAMP)
	$(BIN)/rfidloc openapi --output openapi.yaml

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .mypy_cache
