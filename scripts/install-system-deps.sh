#!/usr/bin/env bash
# System packages the firmware build and the emulated-chip tests need (Debian/Ubuntu).
#   - qemu-system-arm: the STM32F405 `netduinoplus2` machine the firmware runs on in tests
#   - lld, llvm: the linker and objcopy for the thumbv7em image
#   - python3-venv: `python3 -m venv` for make's .venv (when ensurepip is missing)
#   - rustc-web, cargo-web, rust-web-src: the fallback toolchain that builds `core` for
#     thumbv7em-none-eabihf from source when rustup cannot install that target (no network to
#     rustup's servers). Not needed when `rustup target add thumbv7em-none-eabihf` worked.
#
# Run by `make demo` and `make test` (target `system-deps`) before anything else.
# Idempotent and silent when everything is present. Otherwise installs what is missing with
# apt-get (through sudo when not root; apt's output goes to a log file) and prints one line
# saying what it installed, or one line saying why it could not and what to run instead
# (exit status 1).
set -uo pipefail

need=()
command -v qemu-system-arm >/dev/null 2>&1 || need+=(qemu-system-arm)
command -v ld.lld >/dev/null 2>&1 || need+=(lld)
command -v llvm-objcopy >/dev/null 2>&1 || need+=(llvm)
# `python3 -m venv` (make's .venv) needs ensurepip, a separate package on Debian.
if command -v python3 >/dev/null 2>&1 && ! python3 -c "import ensurepip" >/dev/null 2>&1; then
    need+=(python3-venv)
fi
if ! rustup target list --installed 2>/dev/null | grep -qx thumbv7em-none-eabihf; then
    [ -x /usr/bin/rustc ] || need+=(rustc-web)
    [ -x /usr/bin/cargo ] || need+=(cargo-web)
    [ -d /usr/lib/rustlib/src/rust/library ] || need+=(rust-web-src)
fi
[ ${#need[@]} -eq 0 ] && exit 0

fail() {
    echo "install-system-deps: error: cannot install ${need[*]}: $*;" \
        "install them yourself (Debian/Ubuntu: apt-get install -y ${need[*]})" >&2
    exit 1
}

command -v apt-get >/dev/null 2>&1 || fail "no apt-get on this system"
sudo=()
if [ "$(id -u)" -ne 0 ]; then
    command -v sudo >/dev/null 2>&1 || fail "not root and sudo is not installed"
    # Without a terminal sudo cannot ask for a password: fail at once instead of hanging.
    if [ -t 0 ]; then sudo=(sudo); else sudo=(sudo -n); fi
fi
log="${TMPDIR:-/tmp}/omniadrc-install-system-deps.log"
{
    "${sudo[@]}" apt-get update -qq &&
        "${sudo[@]}" env DEBIAN_FRONTEND=noninteractive \
            apt-get install -y -qq --no-install-recommends "${need[@]}"
} >"$log" 2>&1 || fail "apt-get failed (last line: $(tail -n 1 "$log" 2>/dev/null)); full log $log"
for tool in qemu-system-arm ld.lld llvm-objcopy; do
    command -v "$tool" >/dev/null 2>&1 || fail "$tool is still missing after apt-get install"
done
echo "install-system-deps: installed ${need[*]}"
