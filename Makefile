# skelfuse developer and user entry points. `make run` and `make test` set everything up.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
LOCK := deploy/lock/dev-linux-$(shell uname -m).txt

export DEPTHAI_TELEMETRY := 0
export ORT_DISABLE_TELEMETRY := 1
export MPLBACKEND := Agg

.PHONY: setup lock run run-view run-video test check bench clean install uninstall models

MODELS_BUILT := models/build/check.json

setup: $(STAMP) $(MODELS_BUILT)

# The venv from the lock (deploy/venv.sh checks the machine first and names any missing
# system package); run again when the lock, the script or pyproject.toml changes, and it
# keeps a venv that is still exactly the lock (then only skelfuse is installed again).
$(STAMP): deploy/venv.sh deploy/lock/build.txt $(wildcard $(LOCK)) pyproject.toml
	PYTHON=$(PYTHON) bash deploy/venv.sh $(VENV) dev
	touch $(STAMP)

# Re-resolve deploy/lock/ from pyproject.toml with uv (UPGRADE=1: newest allowed versions).
lock:
	PYTHON=$(PYTHON) UPGRADE=$(UPGRADE) bash tools/lock.sh

# The BlazePose ONNX files (models/manifest.toml): built when missing, then cached.
$(MODELS_BUILT): models/manifest.toml daemon/skelfuse/pose/convert.py daemon/skelfuse/pose/build.py | $(STAMP)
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
	rm -rf $(VENV) $(VENV).previous bench-results build *.egg-info daemon/*.egg-info models/build
