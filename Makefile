# The two commands of the README: `make demo` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint unit install bench clean

$(BIN)/python:
	$(PY) -m venv $(VENV)

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev]'
	# byte code of the project's own packages (an editable install has none, and where
	# PYTHONDONTWRITEBYTECODE is set every command would compile them again: ~0.17 s a run)
	$(BIN)/python -m compileall -q -j 0 hil_base drivers perception slam hil hil_mocks logs
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/hil demo -o out/demo --force

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy

unit: $(STAMP)
	$(BIN)/pytest -q

test: lint unit

bench: $(STAMP)
	for b in benchmarks/bench_*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) out .pytest_cache .mypy_cache .ruff_cache
