# Quick start: `make run` and `make test`. Both create .venv and build the FMUs when they are
# missing; `make run` installs what running needs (the core, plot, live and mesh), `make test` adds
# the test extras (pytest, dask, scipy, pythonfmu ...) and the plants those build.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
RUN_STAMP := $(VENV)/.installed-run
STAMP := $(VENV)/.installed
OWN_FMUS := build/fmus/fmi2/Pendulum.fmu build/fmus/fmi3/Pendulum.fmu \
        build/fmus/fmi2/FrictionPendulum.fmu build/fmus/fmi3/FrictionPendulum.fmu \
        build/fmus/fmi2/PendulumME.fmu build/fmus/fmi3/PendulumME.fmu \
        build/fmus/fmi2/Gear.fmu build/fmus/fmi3/Gear.fmu build/ssp/GearedArm.ssp
EXTERNAL_FMUS := build/fmus/pythonfmu/PyPendulum.fmu build/fmus/pythonfmu3/PyStateSpace.fmu \
        build/fmus/pythonfmu3/PyArmStop.fmu
FMUS := $(OWN_FMUS) $(EXTERNAL_FMUS)

.PHONY: run test viewer-test lint fmus viewer reference paper soak bench bench-realtime starts clean

$(RUN_STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[plot,live,mesh]'
	touch $(RUN_STAMP)

$(STAMP): $(RUN_STAMP)
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(STAMP)

$(OWN_FMUS) &: $(RUN_STAMP) $(wildcard plant_fmu/src/*.c plant_fmu/src/*.h plant_fmu/*.py plant_fmu/ssp/*.py scenarios/ssp/*)
	$(BIN)/cosim build-fmu --own

# the plants of plant_fmu/external: their generators (pythonfmu, pythonfmu3) are test extras
$(EXTERNAL_FMUS) &: $(STAMP) $(OWN_FMUS) $(wildcard plant_fmu/external/*.py)
	$(BIN)/cosim build-fmu

fmus: $(FMUS)

run: $(OWN_FMUS)
	$(BIN)/cosim run default --duration 20 --out runs/make-run --force

NODE_VALIDATOR := build/node/node_modules/@mcap/core

# Foxglove's TypeScript MCAP reader, the second validator of the trace tests
$(NODE_VALIDATOR):
	npm install --prefix build/node --no-audit --no-fund @mcap/core @foxglove/wasm-zstd

FOXGLOVE_SCHEMAS := build/foxglove-schemas/node_modules/@foxglove/schemas

# Foxglove's published JSON Schemas, which tests/system/test_foxglove.py checks the trace's
# well-known messages against, and the version orchestrator/trace/foxglove_schemas.json was
# taken from (scripts/foxglove_schemas.py)
$(FOXGLOVE_SCHEMAS):
	npm install --prefix build/foxglove-schemas --no-audit --no-fund @foxglove/schemas@2.1.0

VIEWER := build/viewer/node_modules/.cosim-installed
CHROMIUM := /usr/bin/chromium

# The viewer tests/system/test_viewer*.py open traces in: Foxglove Studio's open-source core (the
# prebuilt web bundle of @foxglove/studio-base 1.48.0, its last MPL release) on the host page of
# tests/helpers/viewer, in Debian's Chromium driven by playwright-core (no browser download)
$(CHROMIUM):
	if [ "$$(id -u)" = 0 ]; then SUDO=; else SUDO=sudo; fi; \
	$$SUDO apt-get update && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y chromium

$(VIEWER):
	npm install --prefix build/viewer --no-audit --no-fund @foxglove/studio-base@1.48.0 \
	    react@17.0.2 react-dom@17.0.2 playwright-core@1.66.1
	touch $@

viewer: $(CHROMIUM) $(VIEWER)

# ruff, and the layer contracts of pyproject.toml (docs/ARCHITECTURE.md)
lint: $(STAMP)
	$(BIN)/ruff check agents leader orchestrator plant_fmu tests scripts
	$(BIN)/lint-imports --no-cache

# tests/unit (pure functions, FMUs in-process) and tests/system (processes, the bus, traces)
test: lint $(FMUS) $(NODE_VALIDATOR) $(FOXGLOVE_SCHEMAS) $(CHROMIUM) $(VIEWER)
	$(BIN)/python -m pytest -q -n 2 --dist loadfile

# Foxglove Studio 1.48 in Debian's chromium opening every kind of trace and the live view
# (tests/system/test_viewer.py, part of make test), alone
viewer-test: $(FMUS) $(FOXGLOVE_SCHEMAS) $(CHROMIUM) $(VIEWER)
	$(BIN)/python -m pytest -q -m viewer tests/system/test_viewer.py

reference: $(OWN_FMUS)
	$(BIN)/cosim reference default --out runs/reference --force

paper: $(OWN_FMUS)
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
