# netsusp — the two set-up commands are `make run` and `make test`.
PY      ?= python3
VENV    ?= .venv
BIN     := $(VENV)/bin
SCENARIO ?= scenarios/table2_a.toml
# socketcan | vm | udp; empty: the first that works here (docs/nodes.md, Transport tiers)
TRANSPORT ?=
# realtime scenarios: SCHED_FIFO priority, e.g. RT=50 (docs/nodes.md, Realtime scheduling)
RT ?=
STAMP   := $(VENV)/.installed

.PHONY: all venv install test test-fast test-docker lint typecheck bench run tables clean

all: test

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

venv install: $(STAMP)

# Two passes.  First every test but the SocketCAN ones on two workers (pytest-xdist; a
# module's tests on one worker, so its fixtures are made once); then the SocketCAN ones
# (marker vcan) alone: they share one qemu VM (tests/conftest.py), which takes both cores,
# and they hold realtime runs.  Both passes run; make fails if either did.  The docker test
# (tests/test_docker.py, minutes) is make test-docker (.ci/run runs both).
test: $(STAMP)
	rc=0; \
	$(BIN)/python -m pytest -q -m "not vcan and not docker" -n 2 --dist loadscope --durations=25 || rc=$$?; \
	$(BIN)/python -m pytest -q -m "vcan and not docker" --durations=25 || rc=$$?; \
	exit $$rc

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not vcan and not slow"

# docker/: the image built with podman from a Debian base (no registry needed), a lockstep
# run in it, the compose stack as far as the kernel allows (docker/README.md). podman-compose
# comes from PyPI with the dev extras: Debian 12's 1.0.3 breaks network_mode: host.
test-docker: $(STAMP)
	$(BIN)/python -m pytest -q -rs tests/test_docker.py

lint: $(STAMP)
	$(BIN)/ruff check netsusp_core nodes tests benchmarks

typecheck: $(STAMP)
	$(BIN)/mypy netsusp_core nodes

bench: $(STAMP)
	$(BIN)/python -m benchmarks.run --out BENCHMARKS.md

tables: $(STAMP)
	$(BIN)/netsusp tables

run: $(STAMP)
	$(BIN)/python -m netsusp_nodes.run.launch --scenario $(SCENARIO) $(if $(TRANSPORT),--transport $(TRANSPORT)) $(if $(RT),--rt $(RT)) $(if $(MQTT),--mqtt $(MQTT))

clean:
	rm -rf $(VENV) results .pytest_cache .mypy_cache .ruff_cache
