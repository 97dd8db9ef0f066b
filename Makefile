# Quick start: `make demo` and `make test`. Both create .venv on first use: `make demo`
# installs the package (what the demo runs), `make test` adds the test extra (pytest and
# the optional parts the suite exercises: PettingZoo, Gymnasium, Ray, MuJoCo Warp, Sphinx).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
BASE := $(VENV)/.installed-base
TEST := $(VENV)/.installed-test
DEV := $(VENV)/.installed-dev
DOCS := $(VENV)/.installed-docs
OUT ?= runs/demo
# `make test` runs the suite on this many pytest-xdist workers, a test file per worker at a
# time (module fixtures are built once); TEST_WORKERS=0 runs it in one process.
TEST_WORKERS ?= 2

.PHONY: demo test lint media clean clean-kernels venv mutation docs

venv: $(BASE)

$(BASE): pyproject.toml setup.py
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e .
	touch $@

$(TEST): $(BASE)
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $@

$(DEV): $(TEST)
	$(BIN)/python -m pip install -q -e '.[dev]'
	touch $@

$(DOCS): $(BASE)
	$(BIN)/python -m pip install -q -e '.[docs]'
	touch $@

demo: $(BASE)
	$(BIN)/python scripts/demo.py --out $(OUT)

test: $(TEST)
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile

# Mutation testing (the docs' Development page, "Mutation testing"); not part of `make test`. A long run:
# `make mutation MODULES="control motor"` runs some modules (scripts/mutation.py).
mutation: $(DEV)
	$(BIN)/python -m pip install -q -e '.[mutation]'
	nice -n 10 $(BIN)/python scripts/mutation.py $(MODULES)

lint: $(DEV)
	$(BIN)/ruff check .

# The Sphinx site into docs/_build/html (open docs/_build/html/index.html from disk);
# warnings are errors; the tutorial notebook is executed as the site is built.
docs: $(DOCS)
	$(BIN)/sphinx-build -W --keep-going -q -b html docs docs/_build/html

media: $(BASE)
	$(BIN)/python scripts/make_media.py

clean: clean-kernels
	rm -rf $(VENV) runs build *.egg-info mutants docs/_build docs/jupyter_execute

# numba's kernel caches (docs' Development page): a kernel's cache is checked against its own
# file only, so after editing a kernel another file calls, remove them all
clean-kernels:
	find rendezvous -path '*/__pycache__/*' \( -name '*.nbi' -o -name '*.nbc' \) -delete
