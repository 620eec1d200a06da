# Entry points: `make test` and `make demo` work on a fresh machine (they create .venv).
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
SOURCES := $(shell find crates python -name '*.rs' -o -name '*.py' -o -name '*.pyi' -o -name 'Cargo.toml') Cargo.toml pyproject.toml

.PHONY: install test test-rust test-python bench lint format demo clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

# Editable install: maturin builds dexman._core (release) into python/dexman.
$(STAMP): $(PY) $(SOURCES)
	$(PY) -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

install: $(STAMP)

test: test-rust test-python

test-rust:
	cargo test --workspace --exclude dexman-py

test-python: $(STAMP)
	$(PY) -m pytest

bench: $(STAMP)
	$(PY) benchmarks/geom.py --quick
	$(PY) benchmarks/kinematics.py --quick

lint: $(STAMP)
	cargo fmt --all --check
	cargo clippy --workspace --all-targets -- -D warnings
	$(VENV)/bin/ruff check python tests benchmarks tools
	$(VENV)/bin/ruff format --check python tests benchmarks tools

format: $(STAMP)
	cargo fmt --all
	$(VENV)/bin/ruff format python tests benchmarks tools

demo:
	@echo "make demo arrives with the curation engine (dexman curate); nothing to run yet."

clean:
	rm -rf $(VENV) target python/dexman/*.so
