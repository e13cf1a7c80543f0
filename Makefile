# Two commands matter: `make demo` and `make test`. Both set everything up first.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install test test-all demo bench lint clean

install: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

lint: install
	$(BIN)/ruff check daq protocols analysis tests
	$(BIN)/mypy
	$(BIN)/lint-imports

# The default suite skips tests marked `slow`; CI (CI=true) and `make test-all` run them too.
ifeq ($(CI),true)
# CI has its machine to itself: the tests run on both of its cores.
TEST_MARK := -n 2
else
TEST_MARK := -m "not slow"
endif

test: lint
	$(BIN)/pytest -q $(TEST_MARK) $(PYTEST_ARGS)

test-all: lint
	$(BIN)/pytest -q $(PYTEST_ARGS)

demo: install
	$(BIN)/analyze demo --out out/demo

bench: install
	$(BIN)/pytest -q -s tests/benchmarks -o addopts="" -p no:cacheprovider

clean:
	rm -rf out .pytest_cache .mypy_cache .ruff_cache .grimp_cache .import_linter_cache
