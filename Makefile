# Fresh machine: only Python ≥ 3.11, pip and make are needed; uv is bootstrapped.
PYTHON ?= python3
UV := $(shell command -v uv 2>/dev/null || echo "$(PYTHON) -m uv")

.PHONY: demo test bench lint uv sync

uv:
	@command -v uv >/dev/null 2>&1 || $(PYTHON) -m uv --version >/dev/null 2>&1 \
		|| $(PYTHON) -m pip install --quiet uv

sync: uv
	$(UV) sync --locked

demo: sync
	$(UV) run sphnn demo

# pytest exits 5 when no test is collected: not a failure of the code.
# -n 2: one pytest-xdist worker per core (most of a test's time is JAX compiling, one thread).
test: sync
	$(UV) run pytest -n 2; rc=$$?; if [ $$rc -eq 5 ]; then exit 0; else exit $$rc; fi

lint: sync
	$(UV) run ruff check src tests benchmarks
