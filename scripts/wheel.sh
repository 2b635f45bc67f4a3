#!/usr/bin/env bash
# Builds the wheel with the firmware images as package data, and checks it.
#
#   scripts/wheel.sh build [--out DIR]       stage firmware/out images, maturin build, check
#   scripts/wheel.sh check WHEEL             the wheel holds every image, byte for byte
#   scripts/wheel.sh install-check WHEEL     fresh venv outside the checkout: install the wheel,
#                                            then firmware-path, emulate, stream and demo --quick
#
# The images come from `bash scripts/firmware.sh build --board all` (firmware/out/); they are
# staged into python/omniadrc/images/<board>/ (git-ignored) only for the build and removed after.
# In the installed package they are omniadrc/images/<board>/<name>.<elf|bin>, found by
# omniadrc.link.emulator.firmware_image and printed by `omniadrc firmware-path`.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${VENV:-$ROOT/.venv}"
STAGE="$ROOT/python/omniadrc/images"
# board/image pairs the wheel carries (keep in step with PACKAGED_IMAGES in link/emulator.py).
IMAGES=(emulator/omniadrc.elf discovery/omniadrc.elf discovery/omniadrc.bin
        discovery/link_echo.elf discovery/link_echo.bin)

die() { echo "wheel.sh: error: $*" >&2; exit 1; }

build() {
    local out="$ROOT/dist"
    if [[ "${1:-}" == "--out" ]]; then out="$2"; fi
    for img in "${IMAGES[@]}"; do
        [[ -f "$ROOT/firmware/out/$img" ]] || \
            die "firmware/out/$img is missing; run: bash scripts/firmware.sh build --board all"
    done
    rm -rf "$STAGE"
    trap 'rm -rf "$STAGE"' EXIT
    for img in "${IMAGES[@]}"; do
        mkdir -p "$STAGE/$(dirname "$img")"
        cp "$ROOT/firmware/out/$img" "$STAGE/$img"
    done
    mkdir -p "$out"
    rm -f "$out"/omniadrc-*.whl
    (cd "$ROOT" && "$VENV/bin/maturin" build --release --quiet --out "$out") 2>&1 \
        | grep -v '^📦\|^🔗\|^🐍\|^⚠\|^💻\|^🛠\|^🍹\|^📡' || true
    local wheel
    wheel="$(ls "$out"/omniadrc-*.whl 2>/dev/null | head -n1)"
    [[ -n "$wheel" ]] || die "maturin built no wheel into $out"
    check "$wheel"
}

check() {
    local wheel="$1"
    [[ -f "$wheel" ]] || die "no wheel at $wheel"
    "$VENV/bin/python" - "$wheel" "$ROOT/firmware/out" "${IMAGES[@]}" <<'PY'
import sys, zipfile
wheel, out, images = sys.argv[1], sys.argv[2], sys.argv[3:]
with zipfile.ZipFile(wheel) as z:
    names = set(z.namelist())
    for img in images:
        member = f"omniadrc/images/{img}"
        if member not in names:
            sys.exit(f"wheel.sh: error: {wheel} lacks {member}")
        with open(f"{out}/{img}", "rb") as f:
            if z.read(member) != f.read():
                sys.exit(f"wheel.sh: error: {member} differs from firmware/out/{img}")
    if not any(n.startswith("omniadrc/_native") for n in names):
        sys.exit(f"wheel.sh: error: {wheel} lacks the native module")
print(f"wheel: {wheel} holds {len(images)} firmware images (identical to firmware/out)")
PY
}

install_check() {
    local wheel
    wheel="$(cd "$(dirname "$1")" && pwd)/$(basename "$1")"
    [[ -f "$wheel" ]] || die "no wheel at $1"
    local tmp
    tmp="$(mktemp -d)"
    # shellcheck disable=SC2064  # expand now: the local is gone when the trap runs
    trap "rm -rf '$tmp'" EXIT
    python3 -m venv "$tmp/venv"
    "$tmp/venv/bin/pip" install --quiet "$wheel"
    # Outside the checkout, so nothing can come from firmware/out/.
    cd "$tmp"
    local omni="$tmp/venv/bin/omniadrc"
    local site
    site="$("$tmp/venv/bin/python" -c 'import omniadrc, pathlib; print(pathlib.Path(omniadrc.__file__).parent)')"
    local flash
    flash="$("$omni" firmware-path)"
    [[ "$flash" == "$site/images/discovery/omniadrc.elf" ]] || die "firmware-path gave $flash"
    [[ "$("$omni" firmware-path --bin)" == "$site/images/discovery/omniadrc.bin" ]] || \
        die "firmware-path --bin"
    echo "firmware-path: $flash"
    # emulate: runs until interrupted; wait for its URL, then Ctrl-C (SIGINT from Python: a
    # background job of a non-interactive shell would ignore it).
    "$tmp/venv/bin/python" - "$omni" "$site" <<'PY'
import signal, subprocess, sys, time
omni, site = sys.argv[1], sys.argv[2]
# SIGINT may be ignored if this script runs in the background; the child must see Ctrl-C.
p = subprocess.Popen([omni, "emulate", "--port", "0"], stdout=subprocess.PIPE,
                     stderr=subprocess.STDOUT, text=True,
                     preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
first = p.stdout.readline()
want = f"(image {site}/images/emulator/omniadrc.elf)"
if not (first.startswith("emulator running: socket://127.0.0.1:") and want in first):
    p.kill()
    sys.exit(f"wheel.sh: error: emulate did not start: {first!r}")
time.sleep(1.0)
p.send_signal(signal.SIGINT)
try:
    rest, _ = p.communicate(timeout=20)
except subprocess.TimeoutExpired:
    p.kill()
    sys.exit("wheel.sh: error: emulate did not stop on Ctrl-C")
if p.returncode != 0:
    sys.exit(f"wheel.sh: error: emulate exited with {p.returncode}: {rest[-300:]!r}")
print("emulate:", first.strip())
PY
    echo "emulate: started and stopped"
    # stream: a short session with the emulated board.
    "$omni" stream --port emulator --source sim --tau 0.2 --duration 2 --json --no-status \
        > "$tmp/stream.json"
    "$tmp/venv/bin/python" -c 'import json,sys; r=json.load(open(sys.argv[1])); print("stream:", json.dumps(r)[:160])' "$tmp/stream.json"
    # demo --quick: the emulator against simulate, the reproduction, the delay table.
    "$omni" demo --quick --no-progress --out "$tmp/demo" > "$tmp/demo.txt"
    tail -n 3 "$tmp/demo.txt"
    echo "install-check: the wheel runs firmware-path, emulate, stream and demo in a fresh venv"
}

case "${1:-}" in
    build) shift; build "$@" ;;
    check) check "$2" ;;
    install-check) install_check "$2" ;;
    *) sed -n '2,12p' "$0"; exit 2 ;;
esac
