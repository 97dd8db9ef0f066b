# Quick start: `make demo` and `make test`. Both create .venv on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
OUT ?= runs/demo

.PHONY: demo test lint media clean venv mutation

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/python scripts/demo.py --out $(OUT)

test: $(STAMP)
	$(BIN)/python -m pytest -q

# Mutation testing (README "Mutation testing"); not part of `make test`. A long run:
# `make mutation MODULES="control motor"` runs some modules (scripts/mutation.py).
mutation: $(STAMP)
	$(BIN)/python -m pip install -q -e '.[mutation]'
	nice -n 10 $(BIN)/python scripts/mutation.py $(MODULES)

lint: $(STAMP)
	$(BIN)/ruff check .

media: $(STAMP)
	$(BIN)/python scripts/make_media.py

clean:
	rm -rf $(VENV) runs build *.egg-info mutants
