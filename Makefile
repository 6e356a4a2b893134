# gucr: the two commands of the README are `make demo` and `make test`.
# Both install what they need (scripts/setup.sh) and are idempotent.

SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
CARGO ?= cargo
VENV := .venv
PY := $(VENV)/bin/python
GUCR := target/release/gucr
export PATH := $(HOME)/.cargo/bin:$(PATH)

.PHONY: all setup build demo test test-rust test-python lint check-deps bench bench-pnp bench-pnp-quick help

all: build

help:
	@echo "make demo       build and run the main job on built-in data, print results"
	@echo "make test       every test: fmt, clippy, layering, cargo tests, pytest"
	@echo "make bench      criterion benchmarks of the pose engine"
	@echo "make bench-pnp  gucr against OpenCV, PoseLib and pycolmap on the same problems (--quick: make bench-pnp-quick)"

setup:
	@scripts/setup.sh

build: setup
	@echo "[build] cargo build --release -p gucr-cli"
	@$(CARGO) build --release -p gucr-cli -p gucr-core --examples --bins

demo: build
	@echo "[demo] the pose engine on generated 360° and pinhole problems with a known pose"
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
	@echo "[test] pytest (gmap reader, peer-benchmark helpers)"
	@$(PY) -m pytest -q crates/gucr-py/tests bench

test: setup lint check-deps test-rust test-python
	@echo "[test] all passed"

bench: setup
	@$(CARGO) bench -p gucr-core --bench pose

bench-pnp: build
	@$(PY) bench/pnp_peers.py

bench-pnp-quick: build
	@$(PY) bench/pnp_peers.py --quick --no-save
