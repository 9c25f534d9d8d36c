# One-command set-up on a fresh machine: `make run` (the main job) and `make test` (the tests).
# torch is installed first, pinned to the CPU wheel that these machines keep on disk; pyproject only asks
# for torch>=2.3, so `pip install sb3-adr` keeps whatever torch (CPU or CUDA) a user already has.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
TORCH ?= torch==2.13.0
# d3rlpy (the oracle baselines of benchmarks/run_all.py) pins gymnasium 1.0.0: it gets its own environment.
ORACLE_VENV ?= .venv-oracle

.PHONY: install oracle-venv run test test-all lint docs clean

install: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet "$(TORCH)"
	$(PY) -m pip install --quiet -e ".[dev]"
	touch $@

oracle-venv: $(ORACLE_VENV)/.installed

$(ORACLE_VENV)/.installed: benchmarks/oracle-requirements.txt
	$(PYTHON) -m venv $(ORACLE_VENV)
	$(ORACLE_VENV)/bin/python -m pip install --quiet "$(TORCH)"
	$(ORACLE_VENV)/bin/python -m pip install --quiet -r benchmarks/oracle-requirements.txt
	touch $@

run: install
	$(PY) benchmarks/run_all.py

test: install oracle-venv
	$(PY) -m pytest -q

test-all: install oracle-venv
	$(PY) -m pytest -q -m "slow or not slow"

lint: install
	$(VENV)/bin/ruff check sb3_adr benchmarks tests
	$(VENV)/bin/ruff format --check sb3_adr benchmarks tests

docs: install
	$(VENV)/bin/mkdocs build --strict --site-dir site

clean:
	rm -rf $(VENV) $(ORACLE_VENV) site build *.egg-info
