# skelfuse developer and user entry points. `make run` and `make test` set everything up.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# Debian packages the project needs; installed by `make setup` when run as root.
# libsystemd-dev and pkg-config: systemd-python (sd_notify, journald) builds from source.
APT_PACKAGES := libsystemd-dev pkg-config

export DEPTHAI_TELEMETRY := 0
export ORT_DISABLE_TELEMETRY := 1
export MPLBACKEND := Agg

.PHONY: setup run run-view run-video test check bench clean install uninstall models

MODELS_BUILT := models/build/check.json

setup: $(STAMP) $(MODELS_BUILT)

$(STAMP): pyproject.toml
	@if [ -n "$(APT_PACKAGES)" ] && [ "$$(id -u)" = 0 ]; then \
	  missing=$$(for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || echo $$p; done); \
	  if [ -n "$$missing" ]; then apt-get update -q && apt-get install -y -q $$missing; fi; \
	fi
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev,models]'
	touch $(STAMP)

# The BlazePose ONNX files (models/manifest.toml): built when missing, then cached.
$(MODELS_BUILT): $(STAMP) models/manifest.toml daemon/skelfuse/pose/convert.py
	$(BIN)/skelfuse build-models

models: $(STAMP)
	$(BIN)/skelfuse build-models

run: setup
	$(BIN)/skelfuse run --config config/skelfuse.toml

# The simulated cell with zones and a robot, and its live 3D view for Foxglove on
# ws://127.0.0.1:8765 (open deploy/foxglove-layout.json; docs/viewing.md). Ctrl-C stops both.
# VIEW_ARGS: more options of `skelfuse view` (e.g. --port 8766, --record cell.mcap).
run-view: setup
	@$(BIN)/skelfuse run --config config/zones-example.toml & daemon=$$!; \
	trap 'kill -TERM $$daemon 2>/dev/null; wait $$daemon' EXIT; \
	$(BIN)/skelfuse view --config config/zones-example.toml $(VIEW_ARGS)

# The daemon on the real video (or edit config/video-example.toml for a webcam).
run-video: setup
	$(BIN)/skelfuse run --config config/video-example.toml

test: setup
	@$(BIN)/python -m compileall -q daemon >/dev/null  # the tests' many daemons start faster
	$(BIN)/pytest -q

check: setup
	$(BIN)/ruff check daemon tests tools
	$(BIN)/ruff format --check daemon tests tools
	$(BIN)/mypy

bench: setup
	$(BIN)/skelfuse bench accuracy --out bench-results
	$(BIN)/skelfuse bench speed --out bench-results
	$(BIN)/skelfuse bench latency --out bench-results
	$(BIN)/skelfuse bench safety --out bench-results
	$(BIN)/skelfuse bench radii --out bench-results
	$(BIN)/skelfuse bench pose --out bench-results

install:
	DESTDIR=$(DESTDIR) KEYS=$(KEYS) IDENTITY=$(IDENTITY) bash deploy/install.sh

uninstall:
	DESTDIR=$(DESTDIR) bash deploy/uninstall.sh

clean:
	rm -rf $(VENV) bench-results build *.egg-info daemon/*.egg-info models/build
