# promplan: the two quick-start commands are `make demo` and `make test`.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
OUT    ?= out/demo

.PHONY: venv install install-dev demo test lint typecheck pytest bench peers clean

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

## Benchmark tables; peers (movement_primitives, mushroom-rl) run from their own venvs
## made by `make peers` (mushroom-rl pins an old numpy), their columns skipped if absent.
PEERS ?= .peers
bench: venv
	$(BIN)/python -m pip install --quiet ".[dev,bench]"
	PROMPLAN_MP_PYTHON=$(abspath $(PEERS))/mp/bin/python \
	PROMPLAN_MUSHROOM_PYTHON=$(abspath $(PEERS))/mushroom/bin/python \
	$(BIN)/python -m benchmarks

peers:
	$(PYTHON) -m venv $(PEERS)/mp
	$(PEERS)/mp/bin/python -m pip install --quiet movement-primitives==0.9.1 pytransform3d
	$(PYTHON) -m venv $(PEERS)/mushroom
	$(PEERS)/mushroom/bin/python -m pip install --quiet mushroom-rl

clean:
	rm -rf $(VENV) build dist *.egg-info out
