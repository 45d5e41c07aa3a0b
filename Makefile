# Two commands: `make demo` runs the default scenario, `make test` runs the suite.
# Both create .venv if missing and (re)install the project when pyproject.toml changes.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast bench clean mutation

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

# the benchmarks of the working tree against a reference commit (benchmarks/REFERENCE,
# or REF=rev), interleaved in one run, ratios printed, history in benchmarks/history.jsonl;
# BENCH=twin-points,radar-array picks some (benchmarks/compare.py)
bench: $(STAMP)
	$(PY) benchmarks/compare.py $(if $(REF),--ref $(REF)) $(if $(BENCH),--only $(BENCH))

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis

# Mutation testing of the four core files (README "Mutation testing"); slow, not in
# `make test` nor CI. Incremental: mutmut re-tests only what changed since the last
# run; `rm -rf mutants` for a fresh one. One worker, niced: the machine is shared.
mutation: $(STAMP)
	$(PY) -m pip install --quiet -e ".[test,mutation]"
	nice -n 10 $(VENV)/bin/mutmut run --max-children 1 > mutants.log 2>&1 || \
	  { tail -c 2000 mutants.log; exit 1; }
	$(PY) -c "$$MUTATION_SCORE"

# Score per file from mutmut's results: killed (tests failed) + timeouts over all
# mutants; survivors and mutants no test reaches count against it.
define MUTATION_SCORE
import json, pathlib, tomllib
cfg = tomllib.loads(pathlib.Path("pyproject.toml").read_text())["tool"]["mutmut"]
killed_codes, timeout_codes = {1, 3}, {36, 24, -24, 152, 255}
tot = [0, 0, 0, 0]
print(f"{'file':28s} {'mutants':>7s} {'killed':>6s} {'timeout':>7s} {'not killed':>10s} {'score':>6s}")
for f in cfg["only_mutate"]:
    codes = list(json.loads(pathlib.Path("mutants", f + ".meta").read_text())["exit_code_by_key"].values())
    k = sum(c in killed_codes for c in codes)
    t = sum(c in timeout_codes for c in codes)
    row = [len(codes), k, t, len(codes) - k - t]
    tot = [a + b for a, b in zip(tot, row)]
    print(f"{f:28s} {row[0]:7d} {row[1]:6d} {row[2]:7d} {row[3]:10d} {(k + t) / max(row[0], 1):6.1%}")
print(f"{'total':28s} {tot[0]:7d} {tot[1]:6d} {tot[2]:7d} {tot[3]:10d} {(tot[1] + tot[2]) / max(tot[0], 1):6.1%}")
print("survivors: .venv/bin/mutmut results; one: .venv/bin/mutmut show NAME")
endef
export MUTATION_SCORE
