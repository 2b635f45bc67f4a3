#!/usr/bin/env bash
# Build, test and emulate the omniadrc firmware (firmware/, its own cargo project).
#
#   scripts/firmware.sh build [--board discovery|emulator|all] [--debug] [--bin NAME]
#   scripts/firmware.sh test  [--debug]                 on-chip tests of the core in QEMU
#   scripts/firmware.sh bench                           instructions per control step (QEMU -icount)
#   scripts/firmware.sh link-check [--steps N]          the firmware image end to end over its UART
#                                                      (needs the built Python module, make develop)
#   scripts/firmware.sh emulate [--port N] [--icount] [--image NAME] [--debug] [--no-build]
#                               [--key FILE]            the link key into the key sector
#   scripts/firmware.sh core                            the core crate alone for the chip (no_std check)
#   scripts/firmware.sh size ELF                        flash / static RAM of an image
#   scripts/firmware.sh toolchain                       say which toolchain would be used
#
# Images are release builds unless --debug (--release is accepted and is the default).
#
# Toolchain: with `rustup target add thumbv7em-none-eabihf` done, plain `cargo build`. Without
# it (no network for rustup), the fallback described in firmware/README.md ("Building"): Debian's
# rustc-web (/usr/bin/rustc, /usr/bin/cargo) builds `core` from rust-web-src with
# `-Zbuild-std=core` (RUSTC_BOOTSTRAP=1, for this build only) and links with ld.lld when
# rust-lld is not runnable. Debian packages: rustc-web cargo-web rust-web-src lld
# qemu-system-arm (plus any llvm-objcopy for the BIN; without one a Python extractor is used).
#
# Images land in firmware/out/<board>/<bin>.elf and .bin. The emulator images are built with
# `--no-default-features --features board-emulator`.
#
# emulate: QEMU netduinoplus2 with the firmware's link UART, USART1 (QEMU's first -serial), on
# tcp:127.0.0.1:PORT (server, no wait; reconnecting is fine); the semihosting console on
# stderr. --icount adds `-icount shift=0,align=off,sleep=on`: one instruction per virtual
# nanosecond, so SysTick counts instructions (the firmware's step_cost), and idle time passes
# in real time (sleep=off would skip it, and the firmware's safety clock would see link
# silence). It runs until interrupted (or the firmware exits through semihosting).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
FW="$ROOT/firmware"
TARGET=thumbv7em-none-eabihf
QEMU="${QEMU:-qemu-system-arm}"
TEST_TIMEOUT="${FIRMWARE_TEST_TIMEOUT:-300}"

die() {
    echo "firmware.sh: error: $*" >&2
    exit 2
}
say() { echo "firmware.sh: $*" >&2; }

# ------------------------------------------------------------------------------ toolchain
CARGO=()
BUILD_STD=()
TOOLCHAIN=""
choose_toolchain() {
    [[ -n "$TOOLCHAIN" ]] && return 0
    if command -v rustup >/dev/null 2>&1 &&
        rustup target list --installed 2>/dev/null | grep -qx "$TARGET"; then
        TOOLCHAIN="rustup (target $TARGET installed): cargo build --target $TARGET"
        CARGO=(cargo)
        return 0
    fi
    local lib=/usr/lib/rustlib/src/rust/library
    if [[ ! -x /usr/bin/rustc || ! -x /usr/bin/cargo || ! -d "$lib/core" ]]; then
        die "no toolchain for $TARGET: either 'rustup target add $TARGET', or install the" \
            "Debian packages: apt-get install -y rustc-web cargo-web rust-web-src lld qemu-system-arm"
    fi
    local linker="rust-lld"
    if ! PATH="/usr/bin:$PATH" rust-lld -flavor gnu --version >/dev/null 2>&1; then
        command -v ld.lld >/dev/null 2>&1 ||
            die "neither rust-lld nor ld.lld runs: apt-get install -y lld"
        linker="ld.lld"
        export CARGO_TARGET_THUMBV7EM_NONE_EABIHF_LINKER=ld.lld
    fi
    TOOLCHAIN="fallback: Debian $(/usr/bin/rustc --version | cut -d' ' -f1-2), core from source (-Zbuild-std=core, RUSTC_BOOTSTRAP=1), linker $linker"
    CARGO=(env "PATH=/usr/bin:$PATH" RUSTC=/usr/bin/rustc RUSTC_BOOTSTRAP=1 /usr/bin/cargo)
    BUILD_STD=(-Zbuild-std=core)
}

find_objcopy() {
    local c
    for c in llvm-objcopy rust-objcopy arm-none-eabi-objcopy; do
        if command -v "$c" >/dev/null 2>&1; then
            echo "$c"
            return 0
        fi
    done
    # Versioned Debian LLVM packages (llvm-14, llvm-22 from rust-web-llvm, ...).
    for c in /usr/bin/llvm-objcopy-*; do
        if [[ -x "$c" ]]; then
            echo "$c"
            return 0
        fi
    done
    return 1
}

# ------------------------------------------------------------------------------ build
board_features() {
    case "$1" in
    discovery) echo "--features board-discovery" ;;
    emulator) echo "--no-default-features --features board-emulator" ;;
    *) die "unknown board '$1' (discovery, emulator, all)" ;;
    esac
}

# build_board BOARD PROFILE [BIN...]: builds, copies ELF + BIN to firmware/out/BOARD/.
build_board() {
    local board="$1" profile="$2"
    shift 2
    local bins=("$@")
    choose_toolchain
    local args=(build --target "$TARGET" "${BUILD_STD[@]}")
    # shellcheck disable=SC2207
    args+=($(board_features "$board"))
    [[ "$profile" == release ]] && args+=(--release)
    local b
    for b in "${bins[@]}"; do args+=(--bin "$b"); done
    say "toolchain: $TOOLCHAIN"
    say "building $board ($profile)${bins[*]:+: ${bins[*]}}"
    (cd "$FW" && "${CARGO[@]}" "${args[@]}")

    local dir="$FW/target/$TARGET/$profile" out="$FW/out/$board" objcopy
    mkdir -p "$out"
    if [[ ${#bins[@]} -eq 0 ]]; then
        bins=(omniadrc link_echo)
        [[ "$board" == emulator ]] && bins+=(core_tests step_bench stack_guard_check)
    fi
    objcopy="$(find_objcopy || true)"
    for b in "${bins[@]}"; do
        [[ -f "$dir/$b" ]] || continue
        cp "$dir/$b" "$out/$b.elf"
        if [[ -n "$objcopy" ]]; then
            "$objcopy" -O binary "$out/$b.elf" "$out/$b.bin"
        else
            python3 "$FW/tools/elf_image.py" bin "$out/$b.elf" "$out/$b.bin"
        fi
    done
    say "BIN written with ${objcopy:-firmware/tools/elf_image.py (no objcopy found)}"
    for b in "${bins[@]}"; do
        [[ -f "$out/$b.elf" ]] || continue
        if [[ "$b" == omniadrc ]]; then
            # The goal of issue 4: flash <= 64 KiB, static RAM <= 32 KiB (1.28 s delay line).
            python3 "$FW/tools/elf_image.py" size "$out/$b.elf" --flash-goal 64 --ram-goal 32 || true
        else
            python3 "$FW/tools/elf_image.py" size "$out/$b.elf"
        fi
        echo "  bin: $out/$b.bin ($(wc -c <"$out/$b.bin") bytes)"
    done
}

cmd_build() {
    local board=all profile=release bins=()
    while [[ $# -gt 0 ]]; do
        case "$1" in
        --board) board="${2:?--board needs a value}"; shift 2 ;;
        --release) profile=release; shift ;;
        --debug) profile=debug; shift ;;
        --bin) bins+=("${2:?--bin needs a value}"); shift 2 ;;
        *) die "build: unknown argument '$1'" ;;
        esac
    done
    case "$board" in
    all)
        build_board discovery "$profile" "${bins[@]}"
        build_board emulator "$profile" "${bins[@]}"
        ;;
    discovery | emulator) build_board "$board" "$profile" "${bins[@]}" ;;
    *) die "unknown board '$board' (discovery, emulator, all)" ;;
    esac
}

# ------------------------------------------------------------------------------ QEMU
need_qemu() {
    command -v "$QEMU" >/dev/null 2>&1 ||
        die "$QEMU not found: apt-get install -y qemu-system-arm"
}

# The QEMU command line is the project's one (python/omniadrc/link/qemu.py, run as a plain
# script: no venv needed): qemu_cmd ARRAY --image ELF [--port N] [--icount NAME].
qemu_cmd() {
    local -n _out="$1"
    shift
    mapfile -t _out < <(python3 "$ROOT/python/omniadrc/link/qemu.py" --qemu "$QEMU" "$@")
    [[ ${#_out[@]} -gt 0 ]] || die "python/omniadrc/link/qemu.py gave no QEMU command"
}

# No QEMU outlives this script: what runs it gets SIGTERM when the script ends in any way
# (setpriv --pdeathsig, util-linux); `timeout --foreground` passes SIGTERM, SIGHUP and a
# terminal's Ctrl-C on to QEMU.
guard=()
if setpriv --help 2>/dev/null | grep -q -- --pdeathsig; then
    guard=(setpriv --pdeathsig TERM --)
fi

cmd_test() {
    local profile=release
    while [[ $# -gt 0 ]]; do
        case "$1" in
        --debug) profile=debug; shift ;;
        *) die "test: unknown argument '$1'" ;;
        esac
    done
    need_qemu
    build_board emulator "$profile" core_tests stack_guard_check
    local elf="$FW/out/emulator/core_tests.elf" status=0
    say "running $elf in QEMU netduinoplus2 (timeout ${TEST_TIMEOUT}s)"
    # The semihosting console goes to QEMU's stderr; send it to stdout for test logs.
    local qemu=()
    qemu_cmd qemu --image "$elf"
    "${guard[@]}" timeout --foreground "$TEST_TIMEOUT" "${qemu[@]}" 2>&1 || status=$?
    if [[ $status -eq 124 ]]; then
        say "on-chip tests timed out after ${TEST_TIMEOUT}s"
    elif [[ $status -ne 0 ]]; then
        say "on-chip tests failed (QEMU exit status $status)"
    else
        say "on-chip tests passed"
    fi
    [[ $status -eq 0 ]] || return "$status"
    # The stack guard: reading it must fault (the HardFault handler exits with 102).
    local guard_status=0 output
    qemu_cmd qemu --image "$FW/out/emulator/stack_guard_check.elf"
    output="$("${guard[@]}" timeout --foreground "$TEST_TIMEOUT" "${qemu[@]}" 2>&1)" || guard_status=$?
    echo "$output"
    if [[ $guard_status -eq 102 && "$output" == *"FATAL: hard fault"* ]]; then
        echo "PASS stack_guard_faults"
    else
        echo "FAIL stack_guard_faults (QEMU exit status $guard_status)"
        return 1
    fi
}

cmd_bench() {
    [[ $# -eq 0 ]] || die "bench: no arguments expected"
    need_qemu
    build_board emulator release step_bench >&2
    local elf="$FW/out/emulator/step_bench.elf" status=0
    say "running $elf under -icount shift=0 (one instruction per virtual ns)"
    # stdout: the figures only (fw_instructions_per_step...: N), for make bench.
    local qemu=()
    qemu_cmd qemu --image "$elf" --icount count-only
    "${guard[@]}" timeout --foreground "$TEST_TIMEOUT" "${qemu[@]}" 2>&1 |
        grep -E '^(fw_|step_bench)' || status=$?
    [[ $status -eq 0 ]] || say "step benchmark failed (status $status)"
    return "$status"
}

cmd_link_check() {
    need_qemu
    build_board emulator release omniadrc >&2
    local py="${PYTHON:-}"
    if [[ -z "$py" ]]; then
        if [[ -x "$ROOT/.venv/bin/python" ]]; then py="$ROOT/.venv/bin/python"; else py=python3; fi
    fi
    "${guard[@]}" "$py" "$FW/tools/emulator_check.py" --image "$FW/out/emulator/omniadrc.elf" "$@"
}

# The core crate alone for the chip: proves it is no_std and allocation-free (built from the
# root workspace, into its target directory).
cmd_core() {
    choose_toolchain
    say "toolchain: $TOOLCHAIN"
    (cd "$ROOT" && "${CARGO[@]}" build -p omniadrc-core --release --target "$TARGET" "${BUILD_STD[@]}")
    say "omniadrc-core builds for $TARGET"
}

cmd_emulate() {
    local port=4550 icount=0 image=omniadrc profile=release build=1 key=""
    while [[ $# -gt 0 ]]; do
        case "$1" in
        --port) port="${2:?--port needs a value}"; shift 2 ;;
        --key) key="${2:?--key needs a file}"; shift 2 ;;
        --icount) icount=1; shift ;;
        --image) image="${2:?--image needs a value}"; shift 2 ;;
        --debug) profile=debug; shift ;;
        --no-build) build=0; shift ;;
        *) die "emulate: unknown argument '$1'" ;;
        esac
    done
    [[ "$port" =~ ^[0-9]+$ && "$port" -ge 1 && "$port" -le 65535 ]] ||
        die "--port must be a TCP port number, got '$port'"
    need_qemu
    local elf="$FW/out/emulator/$image.elf"
    if [[ $build -eq 1 ]]; then
        build_board emulator "$profile" "$image" >&2
    fi
    [[ -f "$elf" ]] || die "no emulator image $elf (scripts/firmware.sh build --board emulator --release)"
    # --icount instructions keeps sleep=on: the guest's idle time passes in real time (a live
    # session's clock runs on QEMU's time; sleep=off would jump it ahead whenever the guest
    # idles, which looks like link silence; bench keeps sleep=off: step_bench never idles).
    local qemu=() extra=()
    [[ $icount -eq 1 ]] && extra=(--icount instructions)
    if [[ -n "$key" ]]; then
        [[ -f "$key" ]] || die "--key $key: no such key file (omniadrc keygen --out $key)"
        extra+=(--key "$key")
    else
        say "no --key: the board has no link key and refuses to arm (docs/security.md)"
    fi
    qemu_cmd qemu --image "$elf" --port "$port" "${extra[@]}"
    say "link UART (USART1) on tcp:127.0.0.1:$port (pyserial: socket://127.0.0.1:$port)"
    exec "${guard[@]}" "${qemu[@]}"
}

main() {
    local cmd="${1:-}"
    [[ $# -gt 0 ]] && shift
    case "$cmd" in
    build) cmd_build "$@" ;;
    test) cmd_test "$@" ;;
    emulate) cmd_emulate "$@" ;;
    bench) cmd_bench "$@" ;;
    link-check) cmd_link_check "$@" ;;
    core) cmd_core "$@" ;;
    size) python3 "$FW/tools/elf_image.py" size "${1:?size needs an ELF}" ;;
    toolchain)
        choose_toolchain
        echo "$TOOLCHAIN"
        ;;
    *)
        sed -n '2,30p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'
        [[ -z "$cmd" || "$cmd" == -h || "$cmd" == --help ]] || exit 2
        ;;
    esac
}

main "$@"
