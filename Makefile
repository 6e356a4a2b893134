# gucr: the two commands of the README are `make demo` and `make test`.
# Both install what they need (scripts/setup.sh) and are idempotent.

SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
CARGO ?= cargo
VENV := .venv
PY := $(VENV)/bin/python
GUCR := target/release/gucr
# After a `gucr localise` of a batch: exit 3 (some queries were not
# localised, each reported in its poses.jsonl) goes on with a note; any
# other failure, a usage error (2) included, stops make.
PARTIAL_OK = { rc=$$?; [ $$rc -eq 3 ] && echo "  (some queries were not localised: exit 3; see their lines in poses.jsonl)" >&2; [ $$rc -eq 3 ]; }
export PATH := $(HOME)/.cargo/bin:$(PATH)
# The viewer renders off-screen (wgpu on lavapipe): give it a private runtime dir.
export XDG_RUNTIME_DIR ?= /tmp/gucr-runtime-$(shell id -u)
_xdg := $(shell mkdir -p -m 700 $(XDG_RUNTIME_DIR))

.PHONY: fuzz soak all setup setup-web build demo demo-pose test test-rust test-rust-linted test-python test-sfm test-web test-web-quick py-wheel wheel fmt-check lint check-deps check-docs bench bench-threads bench-pnp bench-pnp-quick bench-pipeline bench-mapping help train-default map

all: build

help:
	@echo "make demo       build, make a synthetic city and its map, localise its queries, print the metrics"
	@echo "make demo-pose  the pose engine alone on generated problems"
	@echo "make test       every test: fmt, clippy, layering, cargo tests, pytest, the web viewer in headless Chromium"
	@echo "make test-sfm   gucr sfm (COLMAP via pycolmap) on a synthetic city's panoramas against the true camera centres (minutes)"
	@echo "make test-web   the web viewer (wasm32) served by gucr view --serve with a tiny city's trail, ground truth and panoramas, checked in headless Chromium"
	@echo "make fuzz [FUZZ_SECONDS=3600]  mutation fuzzing of every reader (gmap, dataset, COLMAP, OpenSfM, label PNG, npy, PLY, ONNX scan, poses.jsonl, palette, HTTP), FUZZ_SECONDS each"
	@echo "make soak       gucr localise on 1,000 queries with 10% hostile files, killed 3 times and resumed, against an uninterrupted run"
	@echo "make wheel      the release wheel and sdist of the gucr Python package into dist/, installed and tested in a clean venv"
	@echo "make bench      criterion benchmarks of the pose engine"
	@echo "make bench-threads  RANSAC on 1 and 2 threads in turn, against 2 one-thread runs at once (the machine's ceiling)"
	@echo "make map DATA=<database folder> OUT=<map.gmap> [MINUTES=30] [ARGS='trainer options']"
	@echo "                map a city: statistics, training for MINUTES, export, calibration (python -m gucr_train.map)"
	@echo "make train-default  retrain maps/default.gmap on the demo city with make map (CPU, ~35 min)"
	@echo "make bench-mapping  the mapping recipe on a city of another seed: pixel and pose targets, curve against minutes"
	@echo "make bench-pnp  gucr against OpenCV, PoseLib and pycolmap on the same problems (--quick: make bench-pnp-quick)"
	@echo "make bench-pipeline  gucr localise against a Python reference pipeline (onnxruntime + numpy + PoseLib)"

setup:
	@scripts/setup.sh

build: setup
	@echo "[build] cargo build --release -p gucr-cli"
	@$(CARGO) build --release -p gucr-cli

# The main job on built-in data: a SceneCity-like city (small preset: 100
# buildings, 1,146 database panoramas, 3 x 300 queries), its map, and oracle
# localisation of every query set with 0.3 m coordinate noise and 10% wrong
# labels, beside the default map's network (maps/default.gmap). It also
# installs the Python bindings into .venv, so that the trainer's commands
# (train/README.md) run there afterwards.
DEMO_CITY := out/city
DEMO_OUT := out/demo
DEFAULT_MAP := maps/default.gmap
# The oracle's coordinates are 0.3 m off: at the 5-30 m the buildings are seen
# from that is 0.6-3.4 degrees, so its inlier threshold is 2 degrees (the
# paper's 0.22 keeps only the luckiest correspondences: 7.4 cm instead of 6 mm).
ORACLE := --oracle --noise-m 0.3 --label-error 0.1 --threshold-deg 2 --quiet

demo: build py-wheel
	@if [ -f $(DEMO_CITY)/database/dataset.json ] && [ -f $(DEMO_CITY)/queries/othercam/dataset.json ]; then \
	  echo "[demo] reusing the city in $(DEMO_CITY)"; \
	else \
	  echo "[demo] gucr synth --preset small --seed 7 --out $(DEMO_CITY)"; \
	  $(GUCR) synth --preset small --seed 7 --out $(DEMO_CITY) --overwrite; \
	fi
	@echo "[demo] gucr map build (point-cloud map and cuboid map)"
	@$(GUCR) map build $(DEMO_CITY)/database --out $(DEMO_CITY)/city.gmap --overwrite
	@$(GUCR) map build $(DEMO_CITY)/database --out $(DEMO_CITY)/cuboids.gmap --cuboids --overwrite
	@echo "[demo] the default map's network (maps/default.gmap) on the database track -> $(DEMO_OUT)"
	@$(GUCR) localise --map $(DEFAULT_MAP) $(DEMO_CITY)/queries/track --out $(DEMO_OUT) \
	  --mcap $(DEMO_OUT)/demo.mcap --quiet || $(PARTIAL_OK)
	@echo "[demo] the oracle (ground truth + 0.3 m noise, 10% wrong labels) through the same pose engine -> $(DEMO_OUT)/oracle"
	@$(GUCR) localise $(ORACLE) --map $(DEMO_CITY)/city.gmap $(DEMO_CITY)/queries/track --out $(DEMO_OUT)/oracle
	@echo "[demo] oracle, 20% of the buildings removed -> $(DEMO_OUT)/missing"
	@$(GUCR) localise $(ORACLE) --map $(DEMO_CITY)/city.gmap $(DEMO_CITY)/queries/missing --out $(DEMO_OUT)/missing
	@echo "[demo] oracle, another camera (offsets, resolution, colour) -> $(DEMO_OUT)/othercam"
	@$(GUCR) localise $(ORACLE) --map $(DEMO_CITY)/city.gmap $(DEMO_CITY)/queries/othercam --out $(DEMO_OUT)/othercam
	@echo "[demo] oracle, the approximate cuboid map -> $(DEMO_OUT)/cuboids"
	@$(GUCR) localise $(ORACLE) --map $(DEMO_CITY)/cuboids.gmap $(DEMO_CITY)/queries/track --out $(DEMO_OUT)/cuboids
	@echo "[demo] picture of the network's run (off-screen viewer) -> out/demo.png"
	@$(GUCR) view --screenshot out/demo.png --map $(DEMO_CITY)/city.gmap --results $(DEMO_OUT) \
	  --gt $(DEMO_CITY)/queries/track --width 1280 --height 720
	@echo "[demo] the network and the oracle on both maps side by side (red, black, blue) -> out/demo-methods.png"
	@$(GUCR) view --screenshot out/demo-methods.png --map $(DEMO_CITY)/city.gmap --gt $(DEMO_CITY)/queries/track \
	  --results $(DEMO_OUT) --label network --results $(DEMO_OUT)/oracle --label oracle \
	  --results $(DEMO_OUT)/cuboids --label "oracle, cuboid map" --width 1280 --height 720
	@echo "[demo] the paper's plots of the same runs (pixels within a distance, sorted errors) -> out/plots"
	@$(GUCR) plot $(DEMO_OUT) $(DEMO_OUT)/oracle $(DEMO_OUT)/cuboids --label network --label oracle \
	  --label "oracle, cuboid map" --out out/plots
	@echo "[demo] network results: $(DEMO_OUT)/metrics.json, poses.jsonl, poses.tum, points.ply, demo.mcap (Foxglove, Rerun); picture: out/demo.png"

# The pose engine alone on generated problems with a known pose.
demo-pose: build
	@$(CARGO) run --release -q -p gucr-core --example pose_demo

# Maps a city: whitening statistics, training for MINUTES of wall time on
# every core (the fast recipe, train/README.md), ONNX export, calibration of
# the RANSAC threshold; any dataset folder (synthetic or imported).
MINUTES ?= 30
ARGS ?=
map: build py-wheel
	@if [ -z "$(DATA)" ] || [ -z "$(OUT)" ]; then \
	  echo "usage: make map DATA=<database folder> OUT=<map.gmap> [MINUTES=30] [ARGS='trainer options']" >&2; exit 2; fi
	@echo "[map] python -m gucr_train.map $(DATA) $(OUT) --minutes $(MINUTES) $(ARGS)"
	@PYTHONPATH=train $(PY) -m gucr_train.map $(DATA) $(OUT) --minutes $(MINUTES) --overwrite $(ARGS)

# The committed default map: make map on the demo city's database (30
# minutes), then gucr localise on its track queries. It was trained from
# random weights, before make map started from the shipped encoder; the
# encoder's pretraining saw this city, so a map from it is not a test of
# unseen cities (bench-mapping is).
TRAIN_DEFAULT := out/train-default
train-default: demo
	@$(MAKE) --no-print-directory map DATA=$(DEMO_CITY)/database OUT=$(TRAIN_DEFAULT)/default.gmap MINUTES=30 ARGS='--encoder none $(ARGS)'
	@mkdir -p maps && cp $(TRAIN_DEFAULT)/default.gmap maps/default.gmap
	@$(GUCR) localise --map maps/default.gmap $(DEMO_CITY)/queries/track --out out/default \
	  --gt $(DEMO_CITY)/queries/track --quiet || $(PARTIAL_OK)
	@cat out/default/metrics.json

# The mapping recipe measured on a city nobody tuned on (bench/mapping.py):
# SEED (default 23), the budgets in MINUTES_LIST, every query set.
bench-mapping: build py-wheel
	@$(PY) bench/mapping.py $(BENCH_MAPPING_ARGS)

fmt-check:
	@echo "[test] cargo fmt --check"
	@$(CARGO) fmt --all -- --check

lint: fmt-check
	@echo "[test] cargo clippy -D warnings"
	@$(CARGO) clippy --workspace --all-targets -- -D warnings

check-deps:
	@scripts/check-deps.sh

# The docs say what is true: every repository path and every `gucr`
# subcommand named in the Markdown files exists.
check-docs:
	@echo "[test] check-docs (paths and gucr subcommands named in the Markdown files)"
	@[ -n "$(TESTED_GUCR)" ] || $(CARGO) build -q -p gucr-cli
	@python3 scripts/check-docs.py --gucr target/debug/gucr

test-rust:
	@echo "[test] cargo test --workspace"
	@$(CARGO) test --workspace

# `make test` lints while it builds: clippy-driver compiles the workspace's
# own crates for the tests (RUSTC_WORKSPACE_WRAPPER and CLIPPY_ARGS, what
# `cargo clippy` itself sets), so every dependency is compiled once. `make
# lint` and then `make test-rust` type-check the dependencies and then build
# them: 441 of the 1,240 CPU-seconds of a clean `cargo clippy` were checks
# that the build repeats. The benches are linted (and compiled) by the second
# command; the lints are the same as `make lint`'s.
CLIPPY_DRIVER := $(shell rustup which clippy-driver 2>/dev/null || command -v clippy-driver 2>/dev/null)
CLIPPY_BUILD = RUSTC_WORKSPACE_WRAPPER="$(CLIPPY_DRIVER)" CLIPPY_ARGS=-D__CLIPPY_HACKERY__warnings__CLIPPY_HACKERY__
test-rust-linted:
	@[ -n "$(CLIPPY_DRIVER)" ] || { echo "error: no clippy-driver: rustup component add clippy (scripts/setup.sh does)" >&2; exit 1; }
	@echo "[test] cargo test --workspace, compiled by clippy-driver (-D warnings)"
	@$(CLIPPY_BUILD) $(CARGO) test --workspace
	@echo "[test] cargo test --workspace --benches --no-run, compiled by clippy-driver (-D warnings)"
	@$(CLIPPY_BUILD) $(CARGO) test -q --workspace --benches --no-run

# The Python bindings (crates/gucr-py): `maturin build` makes the wheel a
# user installs (abi3: one file for CPython 3.9+), and .venv gets that same
# wheel with pip, not an editable build, so that every test runs the package
# as users install it. Redone only when a Rust or Python source of the
# bindings or the core is newer than the stamp. `make test` builds it with the
# dev profile into target/wheels; `make wheel` builds the release wheel and
# the sdist into dist/ and installs that wheel into a clean venv.
PY_WHEEL_STAMP := $(VENV)/.gucr-py-installed
PY_WHEEL_SRC := $(shell find crates/gucr-py/src crates/gucr-py/python crates/gucr-core/src -type f -name '*.rs' -o -type f -name '*.py' -o -type f -name '*.pyi' 2>/dev/null) \
	crates/gucr-py/Cargo.toml crates/gucr-py/pyproject.toml crates/gucr-core/Cargo.toml Cargo.toml Cargo.lock
PY_WHEEL_DIR := target/wheels
MATURIN := $(abspath $(VENV))/bin/maturin

py-wheel: $(PY_WHEEL_STAMP)

$(PY_WHEEL_STAMP): $(PY_WHEEL_SRC)
	@echo "[test] maturin build (the gucr wheel, dev profile) -> $(PY_WHEEL_DIR), pip install it into $(VENV)"
	@rm -f $(PY_WHEEL_DIR)/gucr-*.whl crates/gucr-py/python/gucr/_gucr*.so
	@cd crates/gucr-py && "$(MATURIN)" build --quiet --profile dev --out "$(abspath $(PY_WHEEL_DIR))"
	@$(PY) -m pip install --quiet --force-reinstall --no-deps $(PY_WHEEL_DIR)/gucr-*.whl
	@touch $@

# The release wheel and the sdist into dist/, then the clean-venv install
# test on that wheel (tests/test_install.py).
wheel: setup
	@echo "[wheel] maturin build --release and maturin sdist -> dist/"
	@rm -f dist/gucr-*
	@cd crates/gucr-py && "$(MATURIN)" build --quiet --release --strip --out "$(abspath dist)"
	@cd crates/gucr-py && "$(MATURIN)" sdist --out "$(abspath dist)"
	@ls -l dist/
	@GUCR_WHEEL_DIR=dist $(PY) -m pytest -q tests/test_install.py -p no:cacheprovider

test-python: py-wheel
	@echo "[test] pytest (end to end through the binary, gmap reader, Python bindings, peer-benchmark helpers, trainer)"
	@GUCR_BIN=target/debug/gucr $(PY) -m pytest -q -m "not sfm" tests crates/gucr-py/tests bench train/tests

# gucr sfm on the tiny city's panoramas against the true camera centres
# (minutes: COLMAP's SIFT on the CPU), not in `make test`.
test-sfm: py-wheel
	@$(CARGO) build -q -p gucr-cli
	@GUCR_BIN=target/debug/gucr GUCR_PYTHON=$(abspath $(PY)) $(PY) -m pytest -q -s -m sfm tests/test_sfm.py

# Mutation fuzzing of the readers (fuzz/): FUZZ_SECONDS per target. `make
# test` runs a short fixed run of the same targets (fuzz/tests/short_run.rs).
FUZZ_SECONDS ?= 60
fuzz: setup
	@$(CARGO) run --release -q -p gucr-fuzz -- --seconds $(FUZZ_SECONDS)

# 1,000 queries, 10% hostile files, SIGKILLed three times and resumed,
# against an uninterrupted run (scripts/soak.py); minutes, not in `make test`.
soak: build
	@python3 scripts/soak.py --gucr $(GUCR) --map $(DEFAULT_MAP)

# The cargo tests' gucr (target/debug/gucr) serves check-docs, pytest and
# the web check: none builds its own.
test: TESTED_GUCR = target/debug/gucr
test: setup fmt-check check-deps test-rust-linted check-docs test-python test-web-quick
	@echo "[test] all passed"

# The web viewer in headless Chromium: build it (release, as shipped), serve
# a tiny city, check the page's state and its screenshot.
test-web: setup-web
	@crates/gucr-view/web/test-web.sh

# The same check as `make test` runs it: the wasm in the quick `web-test`
# profile and the gucr the cargo tests built. The slower app needs more of
# Chromium's virtual time before the selected panorama shows (30 s was too
# little, 60 s enough, in 5 s of real time).
test-web-quick: setup-web
	@[ -n "$(TESTED_GUCR)" ] || $(CARGO) build -q -p gucr-cli
	@WEB_PROFILE=web-test VIRTUAL_TIME_MS=90000 GUCR_BIN=target/debug/gucr \
	  crates/gucr-view/web/test-web.sh

# Headless Chromium, the wasm32 target and wasm-bindgen (scripts/build-web.sh
# installs the last two when it runs).
setup-web:
	@scripts/setup.sh --web --no-python

bench: setup
	@$(CARGO) bench -p gucr-core --bench pose

bench-threads: setup
	@$(CARGO) bench -p gucr-core --bench threads

bench-pnp: build
	@$(PY) bench/pnp_peers.py

bench-pnp-quick: build
	@$(PY) bench/pnp_peers.py --quick --no-save

bench-pipeline: build py-wheel
	@$(PY) bench/pipeline_peers.py
