# One-command set-up on a fresh machine: `make run` (the main job) and `make test` (the tests).
# torch is installed first, pinned to the CPU wheel that these machines keep on disk; pyproject only asks
# for torch>=2.3, so `pip install sb3-adr` keeps whatever torch (CPU or CUDA) a user already has.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
TORCH ?= torch==2.13.0

.PHONY: install run test test-all lint docs clean

install: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet "$(TORCH)"
	$(PY) -m pip install --quiet -e ".[dev]"
	touch $@

run: install
	$(PY) benchmarks/run_all.py

test: install
	$(PY) -m pytest -q

test-all: install
	$(PY) -m pytest -q -m "slow or not slow"

lint: install
	$(VENV)/bin/ruff check sb3_adr benchmarks tests
	$(VENV)/bin/ruff format --check sb3_adr benchmarks tests

docs: install
	$(VENV)/bin/mkdocs build --strict --site-dir site

clean:
	rm -rf $(VENV) site build *.egg-info
