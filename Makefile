PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# a Python with the peers installed (benchmarks/requirements-peers.txt), for `make bench`; optional
PEERS_PYTHON ?=

.PHONY: install dev demo test bench clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

install: $(BIN)/python
	$(BIN)/python -m pip install -q -e .

dev: $(BIN)/python
	$(BIN)/python -m pip install -q -e ".[dev]"

demo: install
	$(BIN)/riskmarl demo

test: dev
	$(BIN)/python -m pytest -q -n 2 --dist loadgroup

bench: dev
	$(BIN)/python benchmarks/env_throughput.py
	$(BIN)/python benchmarks/train_throughput.py
	$(BIN)/python benchmarks/speedups.py
	$(BIN)/python benchmarks/peers.py $(if $(PEERS_PYTHON),--peers-python $(PEERS_PYTHON))

clean:
	rm -rf $(VENV) build dist src/*.egg-info .pytest_cache
