# The commands people actually run. `make help` lists them.
SHELL := /bin/bash
CARGO ?= cargo
PY ?= python3

.PHONY: help build demo test test-deps fmt fmt-check clippy test-only bench bench-deps py-deps golden hakari clean

help: ## list targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | sed 's/:.*## /\t/' | column -t -s $$'\t'

build: ## build every binary (release)
	$(CARGO) build --release --workspace --bins

demo: ## set up and run the main job on embedded defaults (no router, nothing to install)
	# Only what the demo runs: the default members' binaries (no tests, benches or ROS 2 bridge),
	# on the dev profile, whose dependencies are at opt-level 3.
	$(CARGO) build --bins
	bash scripts/demo.sh

test: test-deps fmt-check clippy test-only ## installs the test tools, fmt check, clippy -D warnings, and every test

test-deps: ## install (or name) the Python packages and browser the interop tests need
	bash scripts/test-deps.sh

fmt-check:
	$(CARGO) fmt --all -- --check

fmt:
	$(CARGO) fmt --all

clippy:
	$(CARGO) clippy --workspace --all-targets -- -D warnings

test-only:
	# Everything `cargo test` runs, and the binaries the cross-process tests start, in one build
	# with the tests' feature set (dev-dependencies on: building --bins alone would compile the
	# workspace's crates twice); benches are `make bench`'s and clippy checks them. --timings
	# writes the build's long poles to target/cargo-timings/.
	$(CARGO) build --workspace --lib --bins --tests --examples --timings
	$(CARGO) test --workspace
	# Tests end what they start: nothing run from target/ may outlive them.
	bash scripts/no-strays.sh

bench: ## benchmarks, printed as tables side by side with their references
	bash scripts/bench.sh

bench-deps: ## the references `make bench` compares with: gymnasium CarRacing-v3, and PyTorch in .venv-torch (several GB)
	$(PY) -m pip install --quiet "gymnasium==1.*" box2d pygame
	[ -x .venv-torch/bin/python ] || $(PY) -m venv .venv-torch
	.venv-torch/bin/pip install --quiet torch numpy

py-deps: ## Python packages the interop tests use (rosbags, mcap, eclipse-zenoh)
	$(PY) -m pip install --quiet -r scripts/requirements-test.txt

golden: ## regenerate golden CDR bytes with rosbags
	$(PY) protocol/tests/golden/make_golden.py

hakari: ## regenerate hack/ (the workspace-hack crate) after changing dependencies or features
	command -v cargo-hakari >/dev/null || $(CARGO) install cargo-hakari --locked
	$(CARGO) hakari generate && $(CARGO) hakari manage-deps -y

clean:
	$(CARGO) clean
