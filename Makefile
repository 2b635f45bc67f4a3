# omniadrc — the two commands a user needs are `make demo` and `make test`.
#
#   make demo      set everything up in .venv and run the main job on the built-in default
#   make test      set up and run every test and check (Rust, Python, firmware on the emulated chip)
#   make firmware  build the board and emulator firmware images (ELF + BIN), print flash/RAM use
#   make bench     benchmarks that print figures (simulator speed, firmware cost, fuzzing)
#
# Set-up is idempotent: the venv is rebuilt only when pyproject.toml changes, and cargo and
# maturin rebuild only what changed.

SHELL      := /bin/bash
PYTHON     ?= python3
VENV       := .venv
PY         := $(VENV)/bin/python
PIP        := $(VENV)/bin/pip
STAMP      := $(VENV)/.deps-stamp
OUT        ?= out
CARGO      ?= cargo

.PHONY: all demo test firmware bench develop venv lint rust-test py-test firmware-test \
        firmware-emulator firmware-link-check core-thumb clean help

all: test

help:
	@sed -n '1,12p' Makefile

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install --quiet --upgrade pip
	$(PIP) install --quiet "maturin>=1.9.4,<2" numpy matplotlib pyserial tqdm pytest scipy hypothesis ruff motioncapture "dask[distributed]"
	@touch $(STAMP)

venv: $(STAMP)

# Build the Rust extension (release: the simulator is what sweeps run on) into the venv.
develop: $(STAMP)
	@$(VENV)/bin/maturin develop --release --quiet 2>&1 | grep -v '^📦\|^🔗\|^🐍\|^⚠\|^💻\|^🛠' || true
	@$(PY) -c "import omniadrc._native" || { echo "error: the native module did not build"; exit 1; }

demo: develop
	$(MAKE) --no-print-directory firmware-emulator
	$(VENV)/bin/omniadrc demo --out $(OUT)/demo

firmware:
	bash scripts/firmware.sh build --board all

firmware-emulator:
	bash scripts/firmware.sh build --board emulator

firmware-test:
	bash scripts/firmware.sh test

# The core crate must build for the chip: proves it is no_std and allocation-free.
core-thumb:
	bash scripts/firmware.sh core

lint: $(STAMP)
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --workspace --all-targets -- -D warnings
	$(VENV)/bin/ruff check python tests benchmarks firmware/tools
	cd firmware && $(CARGO) fmt -- --check

rust-test:
	$(CARGO) test --workspace --quiet
	$(CARGO) run --release --quiet -p omniadrc-core --example fuzz_protocol -- --cases 20000

py-test: develop
	$(VENV)/bin/pytest -q tests

# The firmware image end to end over its emulated UART (refusals, dedup, delay, safety rules).
firmware-link-check: develop
	bash scripts/firmware.sh link-check

test: lint rust-test core-thumb firmware firmware-test py-test firmware-link-check
	@echo "make test: all checks passed"

bench: develop
	$(CARGO) run --release --quiet -p omniadrc-core --example fuzz_protocol -- --cases 3000000
	$(PY) benchmarks/bench.py
	bash scripts/firmware.sh bench

clean:
	rm -rf $(OUT) target firmware/target
