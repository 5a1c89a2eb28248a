# promplan: the two quick-start commands are `make demo` and `make test`.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
OUT    ?= out/demo

.PHONY: venv install install-dev demo test lint typecheck pytest bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

venv: $(BIN)/python

install: venv
	$(BIN)/python -m pip install --quiet .

install-dev: venv
	$(BIN)/python -m pip install --quiet ".[dev]"

## The main job: the end-to-end demo on the embedded default (no router, no config).
demo: install
	$(BIN)/promplan demo --out $(OUT)

## The whole test suite with ruff and mypy (what CI runs).
test: install-dev lint typecheck pytest

lint:
	$(BIN)/ruff check .

typecheck:
	$(BIN)/mypy

# pytest is run as a script (not `python -m`) so the checkout is not on sys.path:
# the tests import the installed `promplan`, as a user would.
pytest:
	$(BIN)/pytest -q

bench: venv
	$(BIN)/python -m pip install --quiet ".[dev,bench]"
	$(BIN)/python -m benchmarks

clean:
	rm -rf $(VENV) build dist *.egg-info out
