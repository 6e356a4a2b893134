# gucr: the two commands of the README are `make demo` and `make test`.
# Both install what they need (scripts/setup.sh) and are idempotent.

SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
CARGO ?= cargo
VENV := .venv
PY := $(VENV)/bin/python
GUCR := target/release/gucr
export PATH := $(HOME)/.cargo/bin:$(PATH)
# The viewer renders off-screen (wgpu on lavapipe): give it a private runtime dir.
export XDG_RUNTIME_DIR ?= /tmp/gucr-runtime-$(shell id -u)
_xdg := $(shell mkdir -p -m 700 $(XDG_RUNTIME_DIR))

.PHONY: all setup build demo demo-pose test test-rust test-python test-web lint check-deps bench bench-pnp bench-pnp-quick help

all: build

help:
	@echo "make demo       build, make a synthetic city and its map, localise its queries, print the metrics"
	@echo "make demo-pose  the pose engine alone on generated problems"
	@echo "make test       every test: fmt, clippy, layering, cargo tests, pytest"
	@echo "make test-web   the web viewer (wasm32) served by gucr view --serve, checked in headless Chromium"
	@echo "make bench      criterion benchmarks of the pose engine"
	@echo "make bench-pnp  gucr against OpenCV, PoseLib and pycolmap on the same problems (--quick: make bench-pnp-quick)"

setup:
	@scripts/setup.sh

build: setup
	@echo "[build] cargo build --release -p gucr-cli"
	@$(CARGO) build --release -p gucr-cli

# The main job on built-in data: a SceneCity-like city (small preset: 100
# buildings, 1,146 database panoramas, 3 x 300 queries), its map, and oracle
# localisation of every query set with 0.3 m coordinate noise and 10% wrong
# labels (the network lands with the trainer).
DEMO_CITY := out/city
DEMO_OUT := out/demo
ORACLE := --oracle --noise-m 0.3 --label-error 0.1 --quiet

demo: build
	@if [ -f $(DEMO_CITY)/database/dataset.json ] && [ -f $(DEMO_CITY)/queries/othercam/dataset.json ]; then \
	  echo "[demo] reusing the city in $(DEMO_CITY)"; \
	else \
	  echo "[demo] gucr synth --preset small --seed 7 --out $(DEMO_CITY)"; \
	  $(GUCR) synth --preset small --seed 7 --out $(DEMO_CITY) --overwrite; \
	fi
	@echo "[demo] gucr map build (point-cloud map and cuboid map)"
	@$(GUCR) map build $(DEMO_CITY)/database --out $(DEMO_CITY)/city.gmap --overwrite
	@$(GUCR) map build $(DEMO_CITY)/database --out $(DEMO_CITY)/cuboids.gmap --cuboids --overwrite
	@echo "[demo] queries on the database track -> $(DEMO_OUT)"
	@$(GUCR) localise $(ORACLE) --map $(DEMO_CITY)/city.gmap $(DEMO_CITY)/queries/track --out $(DEMO_OUT)
	@echo "[demo] the same poses with 20% of the buildings removed -> $(DEMO_OUT)/missing"
	@$(GUCR) localise $(ORACLE) --map $(DEMO_CITY)/city.gmap $(DEMO_CITY)/queries/missing --out $(DEMO_OUT)/missing
	@echo "[demo] another camera (offsets, resolution, colour) -> $(DEMO_OUT)/othercam"
	@$(GUCR) localise $(ORACLE) --map $(DEMO_CITY)/city.gmap $(DEMO_CITY)/queries/othercam --out $(DEMO_OUT)/othercam
	@echo "[demo] the approximate cuboid map on the track queries -> $(DEMO_OUT)/cuboids"
	@$(GUCR) localise $(ORACLE) --map $(DEMO_CITY)/cuboids.gmap $(DEMO_CITY)/queries/track --out $(DEMO_OUT)/cuboids

# The pose engine alone on generated problems with a known pose.
demo-pose: build
	@$(CARGO) run --release -q -p gucr-core --example pose_demo

lint:
	@echo "[test] cargo fmt --check"
	@$(CARGO) fmt --all -- --check
	@echo "[test] cargo clippy -D warnings"
	@$(CARGO) clippy --workspace --all-targets -- -D warnings

check-deps:
	@scripts/check-deps.sh

test-rust:
	@echo "[test] cargo test --workspace"
	@$(CARGO) test --workspace

test-python:
	@echo "[test] pytest (end to end through the binary, gmap reader, peer-benchmark helpers)"
	@GUCR_BIN=target/debug/gucr $(PY) -m pytest -q tests crates/gucr-py/tests bench

test: setup lint check-deps test-rust test-python
	@echo "[test] all passed"

# The web viewer in headless Chromium (not in `make test`: needs chromium and
# a release wasm build): build, serve a tiny city, check the screenshot.
test-web:
	@crates/gucr-view/web/test-web.sh

bench: setup
	@$(CARGO) bench -p gucr-core --bench pose

bench-pnp: build
	@$(PY) bench/pnp_peers.py

bench-pnp-quick: build
	@$(PY) bench/pnp_peers.py --quick --no-save
