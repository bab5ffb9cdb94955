# Fresh machine: only Python ≥ 3.11, pip and make are needed; uv is bootstrapped.
PYTHON ?= python3
UV := $(shell command -v uv 2>/dev/null || echo "$(PYTHON) -m uv")

.PHONY: demo test bench lint typecheck docs uv sync

uv:
	@command -v uv >/dev/null 2>&1 || $(PYTHON) -m uv --version >/dev/null 2>&1 \
		|| $(PYTHON) -m pip install --quiet uv

sync: uv
	$(UV) sync --locked

demo: sync
	$(UV) run sphnn demo

# pytest exits 5 when no test is collected: not a failure of the code.
# -n 2: one pytest-xdist worker per core (most of a test's time is JAX compiling, one thread);
# worksteal: an idle worker takes queued tests from the busy one (a shorter tail).
test: sync
	$(UV) run pytest -n 2 --dist worksteal; rc=$$?; if [ $$rc -eq 5 ]; then exit 0; else exit $$rc; fi

lint: sync typecheck
	$(UV) run ruff check src tests benchmarks

# Static types of src/ (basedpyright, basic mode; config in pyproject.toml). `make test`
# runs it too (tests/test_house.py), so CI fails on what it reports as an error.
typecheck: sync
	$(UV) run basedpyright

# The documentation site into site/; --strict: a warning (a broken reference, a
# docstring mkdocstrings cannot read) fails the build. `make test` builds it too.
docs: sync
	NO_MKDOCS_2_WARNING=1 $(UV) run mkdocs build --strict
