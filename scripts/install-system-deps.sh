#!/usr/bin/env bash
# System packages the firmware build and the emulated-chip tests need (Debian/Ubuntu).
#   - qemu-system-arm: the STM32F405 `netduinoplus2` machine the firmware runs on in tests
#   - lld, llvm: the linker and objcopy for the thumbv7em image
#   - rustc-web, cargo-web, rust-web-src: the fallback toolchain that builds `core` for
#     thumbv7em-none-eabihf from source when rustup cannot install that target (no network to
#     rustup's servers). Not needed when `rustup target add thumbv7em-none-eabihf` worked.
# Idempotent: does nothing when everything is present.
set -euo pipefail
need=()
command -v qemu-system-arm >/dev/null || need+=(qemu-system-arm)
command -v ld.lld >/dev/null || need+=(lld)
command -v llvm-objcopy >/dev/null || need+=(llvm)
if ! rustup target list --installed 2>/dev/null | grep -q thumbv7em-none-eabihf; then
  [ -x /usr/bin/rustc ] || need+=(rustc-web)
  [ -x /usr/bin/cargo ] || need+=(cargo-web)
  [ -d /usr/lib/rustlib/src/rust/library ] || need+=(rust-web-src)
fi
if [ ${#need[@]} -eq 0 ]; then
  echo "system dependencies: all present"
  exit 0
fi
echo "system dependencies: installing ${need[*]}"
SUDO=""
[ "$(id -u)" -eq 0 ] || SUDO="sudo"
$SUDO apt-get update -qq
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
