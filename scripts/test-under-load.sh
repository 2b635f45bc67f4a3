#!/usr/bin/env bash
# The emulator tests on a loaded machine: tests/test_link_emulator.py, the firmware link
# check (scripts/firmware.sh link-check) and the host session's real-time tests on the
# in-process board, 5 runs in a row, with two busy-loop processes beside them. The busy loops are started here and always stopped by their pids (on success, failure,
# Ctrl-C or SIGTERM; setpriv --pdeathsig stops them even if this script is killed outright).
#   scripts/test-under-load.sh [RUNS]      (default 5; make test-under-load)
set -uo pipefail
cd "$(dirname "$0")/.."
runs="${1:-5}"
[[ "$runs" =~ ^[1-9][0-9]*$ ]] || { echo "test-under-load: RUNS must be a positive integer, got '$runs'" >&2; exit 2; }
py="${PYTHON:-.venv/bin/python}"
guard=()
if setpriv --help 2>/dev/null | grep -q -- --pdeathsig; then guard=(setpriv --pdeathsig KILL --); fi

# The host session's tests that run on the wall clock (the in-process board in real time).
realtime="slow_return_path or whole_link_outage or lost_share or poll_returns or full_collection"
busy=()
child=""
stop_all() {
    local pid
    for pid in $child "${busy[@]}"; do kill "$pid" 2>/dev/null; done
    for pid in $child "${busy[@]}"; do wait "$pid" 2>/dev/null; done
    busy=()
    child=""
}
trap stop_all EXIT
trap 'exit 130' INT
trap 'exit 143' TERM
trap 'exit 129' HUP
# A check runs in the background and is waited for, so that a signal to this script is acted
# on at once (the check, and the QEMU it started, end with it).
run() {
    "${guard[@]}" "$@" &
    child=$!
    wait "$child"
    local status=$?
    child=""
    return "$status"
}
for _ in 1 2; do
    "${guard[@]}" bash -c 'while :; do :; done' &
    busy+=("$!")
done
echo "test-under-load: busy loops running (pids ${busy[*]}), $runs runs"
for ((i = 1; i <= runs; i++)); do
    start=$SECONDS
    if ! run "$py" -m pytest -q -p no:cacheprovider tests/test_link_emulator.py; then
        echo "test-under-load: FAILED in run $i/$runs (tests/test_link_emulator.py)"
        exit 1
    fi
    if ! run bash scripts/firmware.sh link-check; then
        echo "test-under-load: FAILED in run $i/$runs (firmware link check)"
        exit 1
    fi
    if ! run "$py" -m pytest -q -p no:cacheprovider tests/test_session_hostboard.py -k "$realtime"; then
        echo "test-under-load: FAILED in run $i/$runs (real-time session tests)"
        exit 1
    fi
    echo "test-under-load: run $i/$runs passed ($((SECONDS - start)) s)"
done
echo "test-under-load: all $runs runs passed with two busy loops beside them"
