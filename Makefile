# Two entry points for a fresh machine: `make demo` and `make test`. Both install what they
# need into .venv: PyTorch (for libtorch, linked by tampkit-worker only), the Rerun SDK
# (whose `rerun` CLI the tests use to decode recordings), safetensors (the tests read
# checkpoints in Python) and mcap (they read the episodes' MCAP files), then build.
SHELL := /bin/bash
TORCH_VERSION := 2.13.0
VENV := $(CURDIR)/.venv
TORCH_STAMP := $(VENV)/.torch-$(TORCH_VERSION)
RERUN_VERSION := 0.36.3
RERUN_STAMP := $(VENV)/.rerun-$(RERUN_VERSION)
SAFETENSORS_VERSION := 0.6.2
SAFETENSORS_STAMP := $(VENV)/.safetensors-$(SAFETENSORS_VERSION)
MCAP_VERSION := 1.6.0
MCAP_STAMP := $(VENV)/.mcap-$(MCAP_VERSION)
# torch-sys finds libtorch by asking the python3 on PATH (LIBTORCH_USE_PYTORCH=1 is set in
# .cargo/config.toml); the binaries get an rpath to it, so nothing is needed at run time.
export PATH := $(VENV)/bin:$(PATH)
CARGO ?= cargo

.PHONY: demo test build lint venv bench clean-store slurm

demo: build
	./target/debug/tampkit run experiments/smoke.toml
	./target/debug/tampkit report experiments/smoke.toml
	@echo
	@echo "runs:    ./target/debug/tampkit runs   (the sweep's points, their artifacts in .tampkit/)"
	@echo "again:   ./target/debug/tampkit run experiments/smoke.toml   (everything cached)"

test: build slurm
	$(CARGO) test --workspace --no-fail-fast 2>&1 | tee target/test.log; exit $${PIPESTATUS[0]}

# What CI checks beyond the tests: the dependency rule of ARCHITECTURE.md, formatting, and
# clippy with warnings as errors.
lint: venv
	python3 scripts/check_deps.py
	$(CARGO) fmt --all --check
	$(CARGO) clippy --workspace --all-targets -- -D warnings

# Bins and tests in one invocation: one feature resolution, so `make test` after `make demo`
# (or the reverse) rebuilds nothing.
build: venv
	$(CARGO) build --workspace --bins --tests $(BUILD_FLAGS)

venv: $(TORCH_STAMP) $(RERUN_STAMP) $(SAFETENSORS_STAMP) $(MCAP_STAMP)

$(VENV)/bin/python3:
	python3 -m venv $(VENV)

$(TORCH_STAMP): | $(VENV)/bin/python3
	$(VENV)/bin/pip install --quiet --disable-pip-version-check torch==$(TORCH_VERSION)
	touch $@

$(RERUN_STAMP): | $(VENV)/bin/python3
	$(VENV)/bin/pip install --quiet --disable-pip-version-check rerun-sdk==$(RERUN_VERSION)
	touch $@

# The checkpoints' format, read by scripts/psi_reference.py in the tests.
$(SAFETENSORS_STAMP): | $(VENV)/bin/python3
	$(VENV)/bin/pip install --quiet --disable-pip-version-check safetensors==$(SAFETENSORS_VERSION) packaging==25.0
	touch $@

# The MCAP reader (with zstd), which the tests use to read the eval stage's episodes.
$(MCAP_STAMP): | $(VENV)/bin/python3
	$(VENV)/bin/pip install --quiet --disable-pip-version-check mcap==$(MCAP_VERSION)
	touch $@

# The Slurm test starts its own one-node cluster (scripts/slurm_cluster.sh) from Debian 12's
# packages; installed here when missing (about 12 s).
SLURM_PACKAGES := munge slurmctld slurmd slurm-client
slurm:
	@if ! command -v munged > /dev/null || ! command -v slurmctld > /dev/null || ! command -v slurmd > /dev/null || ! command -v sbatch > /dev/null; then \
		SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
		DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -q $(SLURM_PACKAGES) || \
		{ $$SUDO apt-get update -q && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -q $(SLURM_PACKAGES); }; \
	fi

# Medians of a cached `tampkit run` (process start to exit) and other benchmarks.
bench: build
	./target/debug/tampkit bench cached-run experiments/smoke.toml

clean-store:
	rm -rf .tampkit out
