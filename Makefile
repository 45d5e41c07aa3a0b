# Two commands: `make demo` runs the default scenario, `make test` runs the suite.
# Both create .venv if missing and (re)install the project when pyproject.toml changes.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast bench clean

$(PY):
	@$(PYTHON) -c "import sys; sys.exit(sys.version_info < (3, 11))" || \
	  { echo "tunnel-twin needs Python >= 3.11 (PYTHON=$(PYTHON))"; exit 1; }
	$(PYTHON) -m venv $(VENV)

$(STAMP): $(PY) pyproject.toml
	$(PY) -m pip install --quiet -e ".[test]"
	@touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/tunnel-twin compare examples/demo.toml --out runs/demo
	$(VENV)/bin/tunnel-twin plot runs/demo --no-gif

# the suite in parallel over the machine's cores (pytest-xdist; one libsumo per worker)
test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -q -n auto

# everything but the scenario library (marked slow)
test-fast: $(STAMP)
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -q -n auto -m "not slow"

bench: $(STAMP)
	$(PY) benchmarks/bench_sumo.py

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis
