# omniadrc — the two commands a user needs are `make demo` and `make test`.
#
#   make demo      set everything up in .venv and run the main job on the built-in default
#   make test      set up and run every test and check (Rust, Python, firmware on the emulated chip)
#   make firmware  build the board and emulator firmware images (ELF + BIN), print flash/RAM use
#   make bench     benchmarks that print figures (simulator speed, tune time and floor ratio,
#                  firmware cost, fuzzing)
#   make fuzz-long the protocol fuzz campaign at 10^8 cases (opt-in, long)
#   make wheel     the wheel (dist/) with the firmware images; wheel-install-check: fresh venv
#   make test-under-load  the emulator and real-time session tests 5 times beside two busy
#                  loops (opt-in)
#   make mutants   mutation testing of the safety-critical code, survivors listed (opt-in, 24–28 min;
#                  MUTANTS_SHARD=k/n for a sample, MUTANTS_ITERATE=1: Rust retests only its
#                  survivors)
#
# Set-up is idempotent: the system packages are installed only when missing
# (scripts/install-system-deps.sh, silent otherwise), the venv is rebuilt only when
# pyproject.toml changes, and cargo and maturin rebuild only what changed.

SHELL      := /bin/bash
PYTHON     ?= python3
VENV       := .venv
PY         := $(VENV)/bin/python
PIP        := $(VENV)/bin/pip
STAMP      := $(VENV)/.deps-stamp
OUT        ?= out
CARGO      ?= cargo

.PHONY: all demo test firmware bench develop venv lint rust-test py-test firmware-test \
        firmware-emulator firmware-link-check core-thumb fuzz-long wheel wheel-install-check clean help system-deps \
        test-under-load mutants

all: test

help:
	@sed -n '1,/^$$/p' Makefile

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install --quiet --upgrade pip
	$(PIP) install --quiet "maturin>=1.9.4,<2" numpy matplotlib pyserial tqdm pytest scipy hypothesis ruff motioncapture "dask[distributed]" \
		"rerun-sdk>=0.46,<0.47"
	@touch $(STAMP)

venv: $(STAMP)

# qemu-system-arm, lld, llvm and (without the rustup target) Debian's fallback Rust toolchain.
system-deps:
	@bash scripts/install-system-deps.sh

# Build the Rust extension (release: the simulator is what sweeps run on) into the venv.
develop: $(STAMP)
	@$(VENV)/bin/maturin develop --release --quiet 2>&1 | grep -v '^📦\|^🔗\|^🐍\|^⚠\|^💻\|^🛠' || true
	@$(PY) -c "import omniadrc._native" || { echo "error: the native module did not build"; exit 1; }

demo: system-deps develop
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
	$(CARGO) run --release --quiet -p omniadrc-fuzz --bin fuzz_protocol -- --cases 20000

py-test: develop
	$(VENV)/bin/pytest -q tests

# The firmware image end to end over its emulated UART (refusals, dedup, delay, safety rules),
# printed check by check. `make test` runs the same checks in pytest
# (tests/test_firmware_link_check.py).
firmware-link-check: develop
	bash scripts/firmware.sh link-check

# The emulator tests (tests/test_link_emulator.py, the firmware link check) 5 times in a row
# with two busy-loop processes beside them, which the script starts and always stops.
test-under-load: develop firmware-emulator
	bash scripts/test-under-load.sh 5

# Mutation testing (opt-in): cargo-mutants on the protocol crate and the core's controllers and
# supervisor, mutmut on the session's safety paths and the scenario overrides; survivors in
# out/mutants/survivors.md.
mutants: develop firmware-emulator
	bash scripts/mutants.sh all

test: system-deps lint rust-test core-thumb firmware firmware-test py-test wheel
	@echo "make test: all checks passed"

bench: develop
	$(CARGO) run --release --quiet -p omniadrc-fuzz --bin fuzz_protocol -- --cases 3000000
	$(PY) benchmarks/bench.py
	$(PY) benchmarks/tune_bench.py
	bash scripts/firmware.sh bench

# Opt-in (not part of `make test`): the long protocol fuzz campaign, 10^8 cases (about
# 20 minutes on one core of this machine). FUZZ_SEED picks the campaign.
FUZZ_SEED ?= 20261215
fuzz-long:
	$(CARGO) run --release --quiet -p omniadrc-fuzz --bin fuzz_protocol -- --cases 100000000 --seed $(FUZZ_SEED)

# The wheel with the firmware images as package data (emulator ELF, Discovery ELF and BIN),
# into dist/, checked to hold every image byte for byte. wheel-install-check installs it into
# a fresh venv outside the checkout and runs firmware-path, emulate, stream and demo --quick.
wheel: $(STAMP) firmware
	bash scripts/wheel.sh build --out dist

wheel-install-check: wheel
	bash scripts/wheel.sh install-check "$$(ls dist/omniadrc-*.whl | head -n1)"

clean:
	rm -rf $(OUT) target firmware/target
