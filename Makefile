# Two set-up commands on a fresh machine (Python, pip and gcc only):
#   make demo   simulate the default data set and run the full reproduction on it
#   make test   create .venv, install, lint and run the default test suite
PY      ?= python3
VENV    ?= .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
OUT     ?= runs/demo
PROFILE ?= default

.PHONY: demo test test-slow test-browser lint docs bench clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/brakedist reproduce --out $(OUT) --profile $(PROFILE)

# ruff: style and the size of each function; lint-imports: the layer order (pyproject.toml).
lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks
	$(BIN)/lint-imports

# The default suite on TEST_WORKERS processes (pytest-xdist; TEST_WORKERS=0 runs it in one).
# --dist loadfile keeps each test file on one worker, so a module-scoped fixture (a fitted
# tracker, a simulated data set) is built once, not once per worker as plain -n 2 would.
TEST_WORKERS ?= 2

test: $(STAMP) lint
	MPLBACKEND=Agg $(BIN)/pytest -q -n $(TEST_WORKERS) --dist loadfile --durations=15  # the costliest cases, for a slower CPU kind

# Slow end-to-end cases; CI runs them after the default suite.
test-slow: $(STAMP)
	MPLBACKEND=Agg $(BIN)/pytest -q -m slow || [ $$? -eq 5 ]

# The report opened in headless Chromium (needs Debian's chromium and the browser extra).
test-browser: $(STAMP)
	$(BIN)/pip install --quiet -e '.[dev,browser]'
	MPLBACKEND=Agg $(BIN)/pytest -q -m browser || [ $$? -eq 5 ]

# The documentation site (MkDocs, Material, mkdocstrings) into site/; --strict: a broken link,
# a missing page or a docstring the API pages cannot read fails the build.
docs: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --site-dir site

bench: $(STAMP)
	$(BIN)/python benchmarks/run_all.py

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache site
