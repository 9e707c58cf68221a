# Quick start: `make run` and `make test`. Both create .venv, install the project
# with its test extras and build the FMUs when they are missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
FMUS := build/fmus/fmi2/Pendulum.fmu build/fmus/fmi3/Pendulum.fmu \
        build/fmus/fmi2/FrictionPendulum.fmu build/fmus/fmi3/FrictionPendulum.fmu \
        build/fmus/fmi2/PendulumME.fmu build/fmus/fmi3/PendulumME.fmu \
        build/fmus/pythonfmu/PyPendulum.fmu build/fmus/pythonfmu3/PyStateSpace.fmu \
        build/fmus/pythonfmu3/PyArmStop.fmu

.PHONY: run test lint fmus reference paper soak bench bench-realtime starts clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(STAMP)

$(FMUS) &: $(STAMP) $(wildcard plant_fmu/src/*.c plant_fmu/src/*.h plant_fmu/*.py plant_fmu/external/*.py)
	$(BIN)/cosim build-fmu

fmus: $(FMUS)

run: $(FMUS)
	$(BIN)/cosim run default --duration 20 --out runs/make-run --force

NODE_VALIDATOR := build/node/node_modules/@mcap/core

# Foxglove's TypeScript MCAP reader, the second validator of the trace tests
$(NODE_VALIDATOR):
	npm install --prefix build/node --no-audit --no-fund @mcap/core @foxglove/wasm-zstd

FOXGLOVE_SCHEMAS := build/foxglove-schemas/node_modules/@foxglove/schemas

# Foxglove's published JSON Schemas, which tests/system/test_foxglove.py checks the trace's
# well-known messages against
$(FOXGLOVE_SCHEMAS):
	npm install --prefix build/foxglove-schemas --no-audit --no-fund @foxglove/schemas@2

# ruff, and the layer contracts of pyproject.toml (docs/ARCHITECTURE.md)
lint: $(STAMP)
	$(BIN)/ruff check agents leader orchestrator plant_fmu tests scripts
	$(BIN)/lint-imports --no-cache

# tests/unit (pure functions, FMUs in-process) and tests/system (processes, the bus, traces)
test: lint $(FMUS) $(NODE_VALIDATOR) $(FOXGLOVE_SCHEMAS)
	$(BIN)/python -m pytest -q

reference: $(FMUS)
	$(BIN)/cosim reference default --out runs/reference --force

paper: $(FMUS)
	$(BIN)/cosim reference paper --out runs/paper --force

soak: $(FMUS)
	$(BIN)/python -m pytest -q -m soak tests

bench: $(FMUS)
	$(BIN)/cosim bench --levers --write-docs

# issue 30 alone: real-time probes at 2, 3, 5 ms with and without SCHED_FIFO, the minimal pattern, the hops
bench-realtime: $(FMUS)
	$(BIN)/python scripts/realtime_bench.py

# 200 consecutive starts of a 30-step run in the peer mesh (--mesh): stalls, time to step 0
starts: $(FMUS)
	$(BIN)/python scripts/starts.py --starts 200 --out runs/starts

clean:
	rm -rf build runs $(VENV)
