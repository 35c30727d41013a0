# Two commands on a fresh machine: `make demo` and `make test`. Everything installs into .venv.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.stamp-install

.PHONY: install demo test bench results clean

$(STAMP): pyproject.toml
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "need $(PYTHON) on PATH (set PYTHON=...)"; exit 2; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

# the published target files where ../shared has them (the paper's own target data), else a made target
DEMO_TARGETS ?= $(wildcard ../shared/data/otdf)
demo: $(STAMP)
	$(BIN)/dmc demo $(if $(DEMO_TARGETS),--target-dir $(DEMO_TARGETS))

# one worker per core (pytest-xdist); the workers share the JAX compilation cache of tests/conftest.py
test: $(STAMP)
	$(BIN)/python -m pytest tests -n logical --dist worksteal

# RESULTS.md (the benchmark's records), docs/results-archive.md (older profiles) and results/report/ from the
# committed result records (results/), no training.
results: $(STAMP)
	$(BIN)/dmc report results --out results/report --markdown RESULTS.md --archive docs/results-archive.md \
		--findings docs/findings.md --protocol docs/protocol.md --intro docs/results-lead.md \
		--aggregate dmc,dmc-robust,iql,iql-target,otdf --quiet

bench: $(STAMP)
	$(BIN)/pip install -q -e '.[bench]'
	$(BIN)/python bench/run_all.py

clean:
	rm -rf $(VENV) build dist src/*.egg-info
