#!/usr/bin/env bash
# Mutation testing of the safety-critical code (make mutants; opt-in, not part of make test).
#
#   cargo-mutants on frame decoding and validation, in the protocol crate (omniadrc-protocol:
#     {cobs,crc,frame,decoder,validate,message,schema}.rs, the pose gate is validate.rs), against
#     the protocol's tests, and on the controllers and the board supervisor in the core crate
#     (omniadrc-core: controller/*.rs, supervisor/mod.rs), against the core's tests. A mutant
#     rebuilds and tests only its own crate: a protocol mutant costs 0.9 s + 0.2 s of tests,
#     against 2.9 s when the protocol was a module of the core.
#   mutmut on the host session's safety paths (omniadrc.link.session: stop/disarm, commands
#     and their acks, telemetry bookkeeping, the pose verdicts owed, the live metrics, the
#     receive path with its faults on the board's frames in omniadrc.link.faults) and the
#     scenario overrides (omniadrc.scenario), against the fast tests that exercise them
#     (the emulator-board check of test_link_board_state.py included; the minute-long
#     tests/test_link_emulator.py is not used), each mutant's tests fastest first (by
#     mutmut's own stats run), every failure under a mutant logged in
#     out/mutants/mutmut-failures.tsv, and a mutant judged equivalent that was nevertheless
#     reported caught listed in the survivors file with the test that failed.
#
# Prints `mutants_caught:`, `mutants_missed:` and `mutants_timeout:` per tool (and the
# unviable / untested counts), and writes out/mutants/survivors.md: every surviving mutant,
# those judged equivalent (scripts/mutants-equivalent.txt, one line each: the mutant's text,
# " -- ", the reason) marked with their reason.
#
#   scripts/mutants.sh [rust|python|all|report]     (default all; report: the survivors and
#                       figures of the latest runs again, e.g. after editing the equivalents)
#   `all` runs the two tools side by side, cargo-mutants niced (nice 10): the Python part's
#   workers mostly wait on real-time sessions, and the Rust part's builds take the CPU they
#   leave (a whole run 24–28 minutes on a 2-core machine, about 31 one after the other).
#   MUTANTS_SERIAL=1    one tool after the other instead (a quiet machine for each part)
#   MUTANTS_ITERATE=1   cargo-mutants skips the mutants an earlier run caught or found
#                       unviable (--iterate; a mutant whose line moved is tested again); the
#                       figures count the earlier catches. mutmut's part runs whole.
#   MUTANTS_SHARD=k/n   cargo-mutants runs only shard k of n (a sample, for a quick figure)
#   MUTANTS_JOBS=N      parallel cargo-mutants builds (default 1: each rebuild already uses
#                       both cores, and the Python part runs beside it)
#   MUTANTS_PY_JOBS=N   parallel mutmut workers (default 4: most of the selected tests are
#                       real-time sessions that wait on the wall clock, so a worker mostly
#                       sleeps; 33 mutants of FaultInjector.receive took 37 s with two workers,
#                       8 s with six, with the same verdicts; with eight the load failed a
#                       real-time test under two mutants judged equivalent)
#   MUTANTS_PY_PATTERNS="p1 p2"  mutmut runs only the mutants whose names match these globs
#
# Build artifacts are reused: cargo-mutants builds in out/mutants/target, which keeps the
# dependencies built from one run to the next, and incrementally from one mutant to the next;
# mutmut works on a copy of the package (with the already built native module) in
# out/mutants/python.
#
# The core's tests of predictor_design are skipped for the mutants: that module uses only the
# observer and predictor modules, none of the mutated ones, so its tests cannot catch a mutant,
# and one of them (a design search) took 1 of every mutant's 1.1 s of tests. So is the
# supervisor's 400-second drift run (0.36 s of every core mutant's 0.8 s of tests): the same
# latency rule is checked in milliseconds by rule_the_latency_bound_creeps_by_the_drift_allowance.
# So are the tests of the core's modules that use neither controller/ nor supervisor/ (below).
set -uo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
OUT="$ROOT/out/mutants"
what="${1:-all}"
jobs="${MUTANTS_JOBS:-1}"
py_jobs="${MUTANTS_PY_JOBS:-4}"
# `all` runs the two parts side by side (MUTANTS_SERIAL=1: one after the other), the Rust
# part niced so that the Python part's real-time tests keep the CPU they wait for.
serial="${MUTANTS_SERIAL:-}"
rust_nice=0
[[ "$what" == _rust_run ]] && rust_nice=10
# cargo-mutants' time limit per mutant's tests, s (the baseline's take 0.4 s; 20 leaves room
# for the niced part when the Python part fills both cores).
rust_timeout=10
[[ $rust_nice -gt 0 ]] && rust_timeout=20
py="$ROOT/.venv/bin/python"
mkdir -p "$OUT"
survivors="$OUT/survivors.md"
equivalent="$ROOT/scripts/mutants-equivalent.txt"

say() { echo "mutants: $*" >&2; }
die() { echo "mutants: error: $*" >&2; exit 2; }

case "$what" in rust | python | all | report | _rust_run | _python_run) ;;
*) die "unknown part '$what' (rust, python, all, report)" ;;
esac

# The reason a survivor is judged equivalent, from scripts/mutants-equivalent.txt (or empty).
reason_for() {
    [[ -f "$equivalent" ]] || return 0
    awk -v key="$1" -F ' -- ' '$1 == key { print $2; exit }' "$equivalent"
}

# ---------------------------------------------------------------------------------- Rust
run_cargo() {
    local files=() f
    for f in "$@"; do files+=(-f "crates/$f"); done
    local shard=()
    [[ -n "${MUTANTS_SHARD:-}" ]] && shard=(--shard "$MUTANTS_SHARD")
    # MUTANTS_ITERATE=1: skip the mutants an earlier run in out/mutants/cargo caught (after
    # tests were added for the survivors, only those and the untested run again).
    # cargo-mutants lists the earlier unviable ones among its previously_caught.txt; they are
    # kept apart in previously_unviable.txt so that the figures do not count them as caught.
    local earlier_unviable=""
    if [[ -n "${MUTANTS_ITERATE:-}" ]]; then
        shard+=(--iterate)
        earlier_unviable=$(cat "$OUT/cargo/mutants.out/unviable.txt" \
            "$OUT/cargo/mutants.out/previously_unviable.txt" 2>/dev/null | sort -u)
    fi
    say "cargo-mutants: $* (each crate's own tests)"
    # One invocation (one copy of the tree, one baseline build). Profile `mutants`
    # (Cargo.toml): opt-level 1, no debug info. Properties on proptest's default count run 64
    # cases (make test keeps the full count) and do not shrink a failure
    # (PROPTEST_MAX_SHRINK_ITERS=0: a caught mutant needs a failure, not the smallest one).
    # RUST_BACKTRACE=0: with it set to 1 (as in many shells and CI images) every failing test
    # symbolises a backtrace, 0.12 s each, and a caught mutant fails several. `--lib`: the
    # core's tests are its unit tests; the doc-test step would compile the crate a second time
    # for each mutant. The core's tests of modules that use none of the mutated ones (the
    # mutated files are controller/ and supervisor/; of the core's other modules only
    # wire_config uses them) cannot catch a mutant and are skipped: 0.12 s of every core
    # mutant's 0.36 s of tests. (predictor:: stays: the pattern would also skip
    # controller::state_predictor.) Niced: in `all` the Python part runs beside it, and its
    # real-time tests come first.
    #
    # The build artifacts live in a target directory of their own, out/mutants/target, which
    # cargo-mutants does not copy (--gitignore=true: it copies what git tracks): its copy of
    # a file gets a new modification time, so cargo found every copied dependency "rebuilt"
    # and the baseline rebuilt them all (40 s, after copying 9.5 GB for 30 s). The
    # dependencies stay built from one run to the next; the two crates, whose artifacts are
    # named after the path of cargo-mutants' temporary copy, are dropped from it first.
    local target="$OUT/target" d
    for d in deps incremental .fingerprint; do
        rm -rf "$target/mutants/$d"/omniadrc_core-* "$target/mutants/$d"/omniadrc_protocol-* \
            "$target/mutants/$d"/libomniadrc_core-* "$target/mutants/$d"/libomniadrc_protocol-* \
            "$target/mutants/$d"/omniadrc-core-* "$target/mutants/$d"/omniadrc-protocol-*
    done
    CARGO_TARGET_DIR="$target" RUST_BACKTRACE=0 PROPTEST_CASES=64 PROPTEST_MAX_SHRINK_ITERS=0 \
        nice -n "$rust_nice" \
        cargo mutants -p omniadrc-protocol -p omniadrc-core --profile mutants --gitignore=true \
        --no-shuffle --jobs "$jobs" --timeout "$rust_timeout" --build-timeout 600 --cargo-test-arg=--lib \
        "${shard[@]}" "${files[@]}" -o "$OUT/cargo" -- -- --skip predictor_design:: \
        --skip supervisor::tests::rule_a_link_at_its_own_pace_with_drift_is_not_a_backlog \
        --skip angle:: --skip delay_estimator:: --skip delay_line:: --skip fastmath:: \
        --skip kinematics:: --skip metrics:: --skip observer:: --skip reference:: \
        --skip stability:: --skip wheel_speed:: \
        >"$OUT/cargo.log" 2>&1
    local status=$?
    if [[ -n "${MUTANTS_ITERATE:-}" ]]; then
        grep -v '^$' <<<"$earlier_unviable" >"$OUT/cargo/mutants.out/previously_unviable.txt"
    fi
    # 0: all caught; 2: some missed; 3: some timed out; other: the tool failed.
    [[ $status -eq 0 || $status -eq 2 || $status -eq 3 ]] ||
        die "cargo-mutants failed (status $status), see $OUT/cargo.log"
}

cargo_figures() {
    local dir="$OUT/cargo/mutants.out" caught=0 missed=0 timeout=0 unviable=0
    if [[ -d "$dir" ]]; then
        caught=$(wc -l <"$dir/caught.txt")
        missed=$(wc -l <"$dir/missed.txt")
        timeout=$(wc -l <"$dir/timeout.txt")
        unviable=$(wc -l <"$dir/unviable.txt")
        # MUTANTS_ITERATE: the earlier runs' catches and unviable mutants, which this run skipped.
        if [[ -f "$dir/previously_caught.txt" ]]; then
            local earlier=0 earlier_unviable=0
            earlier=$(wc -l <"$dir/previously_caught.txt")
            [[ -f "$dir/previously_unviable.txt" ]] &&
                earlier_unviable=$(wc -l <"$dir/previously_unviable.txt")
            caught=$((caught + earlier - earlier_unviable))
            unviable=$((unviable + earlier_unviable))
        fi
    fi
    {
        echo "cargo-mutants (omniadrc-protocol: decoding/validation, pose gate; omniadrc-core: controllers, supervisor)"
        echo "  mutants_caught: $caught"
        echo "  mutants_missed: $missed"
        echo "  mutants_timeout: $timeout"
        echo "  mutants_unviable: $unviable"
        local viable=$((caught + missed + timeout))
        [[ $viable -gt 0 ]] && echo "  caught_percent: $((100 * (caught + timeout) / viable))"
    } | tee "$OUT/summary-rust.txt"
}

cargo_survivors() {
    local line key why dir="$OUT/cargo/mutants.out"
    echo "## cargo-mutants"
    echo
    for list in missed timeout; do
        [[ -f "$dir/$list.txt" ]] || continue
        while IFS= read -r line; do
            # crates/…/file.rs:LINE:COL: description → the key without line and column
            key=$(sed -E 's/:[0-9]+:[0-9]+: /: /' <<<"$line")
            why=$(reason_for "$key")
            if [[ -n "$why" ]]; then
                echo "- \`$line\` ($list): equivalent: $why"
            else
                echo "- \`$line\` ($list): not killed yet"
            fi
        done <"$dir/$list.txt"
    done
    echo
}

# ---------------------------------------------------------------------------------- Python
#: mutmut mutant-name patterns: the session's safety paths and the scenario module.
PY_PATTERNS=(
    "omniadrc.scenario.*"
    "omniadrc.link.session.xǁSessionǁshutdown__mutmut_*"
    "omniadrc.link.session.xǁSessionǁ_stop_if_running__mutmut_*"
    "omniadrc.link.session.xǁSessionǁcommand__mutmut_*"
    "omniadrc.link.session.xǁSessionǁ_on_telemetry__mutmut_*"
    "omniadrc.link.session.xǁSessionǁ_expect__mutmut_*"
    "omniadrc.link.session.x_realtime_metrics__mutmut_*"
    "omniadrc.link.session.xǁSessionǁpoll__mutmut_*"
    "omniadrc.link.session.xǁSessionǁ_answered_since__mutmut_*"
    "omniadrc.link.faults.xǁFaultInjectorǁreceive__mutmut_*"
    "omniadrc.link.faults.xǁFaultInjectorǁrelease__mutmut_*"
    "omniadrc.link.faults.x_check_receive_side__mutmut_*"
)
# MUTANTS_PY_PATTERNS (space-separated) replaces the list, e.g. for one function.
if [[ -n "${MUTANTS_PY_PATTERNS:-}" ]]; then read -r -a PY_PATTERNS <<<"$MUTANTS_PY_PATTERNS"; fi
PY_TESTS=(conftest.py test_session_hostboard.py test_view.py test_oracles.py test_cli.py test_link_board_state.py
    test_link_faults.py test_link_sources.py test_link_replay_args.py)

stage_python() {
    local stage="$OUT/python"
    [[ -f "$ROOT/python/omniadrc/_native.abi3.so" ]] ||
        die "the native module is not built (make develop)"
    "$py" -c "import mutmut" 2>/dev/null || "$ROOT/.venv/bin/pip" install --quiet "mutmut==3.8.1" ||
        die "cannot install mutmut into .venv"
    # A fresh copy of the package (mutmut keeps its results in mutants/, dropped with it).
    rm -rf "$stage"
    mkdir -p "$stage/src" "$stage/tests"
    cp -r "$ROOT/python/omniadrc" "$stage/src/"
    find "$stage/src" -name __pycache__ -prune -exec rm -rf {} +
    local t
    for t in "${PY_TESTS[@]}"; do cp "$ROOT/tests/$t" "$stage/tests/"; done
    # The shipped scenario files (tests compare them with the package's copy).
    cp -r "$ROOT/scenarios" "$stage/"
    cat >>"$stage/tests/conftest.py" <<'EOF'


#: Wall-time limit of this run, s: 120 until the tests are known (see below).
_WALL_LIMIT_S = [120]


@pytest.fixture(autouse=True, scope="session")
def _wall_clock_limit():
    """Mutation testing only: a mutant that makes the tests hang (waiting, not computing) ends
    as a timeout (mutmut's exit status 36) after the wall-time limit."""
    import os
    import signal

    signal.signal(signal.SIGALRM, lambda *_: os._exit(36))
    signal.alarm(_WALL_LIMIT_S[0])
    yield
    signal.alarm(0)


def pytest_collection_modifyitems(session, config, items):
    """Mutation testing only: the fastest tests first, by the durations of mutmut's stats run
    (mutants/mutmut-stats.json), so that `-x` ends a caught mutant's run at its cheapest
    failing test instead of wherever mutmut's unordered test set puts it. The same tests run
    for a survivor, in another order; a test's verdict does not depend on the order. The
    wall-time limit becomes 20 s plus three times the selected tests' durations (at most
    120 s): a mutant that hangs a fast test costs that, not two minutes."""
    import json
    import math
    import pathlib

    _WALL_LIMIT_S[0] = 120
    stats = pathlib.Path("mutmut-stats.json")
    if not stats.is_file():
        return
    durations = json.loads(stats.read_text()).get("duration_by_test", {})
    if not all(item.nodeid in durations for item in items):
        return
    items.sort(key=lambda item: durations[item.nodeid])
    total = sum(durations[item.nodeid] for item in items)
    _WALL_LIMIT_S[0] = min(120, math.ceil(20 + 3 * total))


def pytest_runtest_logreport(report):
    """Mutation testing only: which test caught which mutant, one line each in
    $MUTANTS_FAILURES (mutant, test, phase, the error's last line), so that a catch can be
    checked: a real-time test that failed for the machine's load, not for the mutant, shows."""
    import os

    path, mutant = os.environ.get("MUTANTS_FAILURES"), os.environ.get("MUTANT_UNDER_TEST")
    if not (report.failed and path and mutant and "__mutmut_" in mutant):
        return
    crash = getattr(getattr(report.longrepr, "reprcrash", None), "message", None)
    last = ((crash or str(report.longrepr)).strip().splitlines() or [""])[0][:300]
    with open(path, "a", encoding="utf-8") as fh:  # one short append per failure
        fh.write(f"{mutant}\t{report.nodeid}\t{report.when}\t{last}\n")
EOF
    cat >"$stage/pyproject.toml" <<'EOF'
[tool.mutmut]
source_paths = ["src/omniadrc/"]
only_mutate = ["src/omniadrc/scenario.py", "src/omniadrc/link/session.py", "src/omniadrc/link/faults.py"]
pytest_add_cli_args = ["-q", "-p", "no:cacheprovider", "-x"]
pytest_add_cli_args_test_selection = ["tests"]
also_copy = ["scenarios"]
use_git_change_detection = false
# The native module runs a thread pool (rayon): fork workers from a server that never ran it.
process_isolation = "forkserver"
EOF
}

run_mutmut() {
    stage_python
    say "mutmut: ${PY_PATTERNS[*]}"
    rm -f "$OUT/mutmut-failures.tsv"
    (
        cd "$OUT/python" &&
            MUTANTS_FAILURES="$OUT/mutmut-failures.tsv" \
            OMNIADRC_EMULATOR_IMAGE="$ROOT/firmware/out/emulator/omniadrc.elf" \
                "$ROOT/.venv/bin/mutmut" run --max-children "$py_jobs" "${PY_PATTERNS[@]}"
    ) >"$OUT/mutmut.log" 2>&1 || die "mutmut failed, see $OUT/mutmut.log"
    (cd "$OUT/python" && "$ROOT/.venv/bin/mutmut" results --all true) >"$OUT/mutmut-results.txt" 2>&1
}

# Results of the selected mutants only: "    NAME: STATUS" lines whose NAME matches a pattern.
mutmut_selected() {
    "$py" - "$OUT/mutmut-results.txt" "${PY_PATTERNS[@]}" <<'EOF'
import fnmatch
import sys

path, patterns = sys.argv[1], sys.argv[2:]
for line in open(path, encoding="utf-8"):
    name, _, status = line.strip().rpartition(": ")
    if name and any(fnmatch.fnmatchcase(name, p) for p in patterns):
        print(f"{name}\t{status}")
EOF
}

mutmut_figures() {
    local rows
    rows=$(mutmut_selected)
    count() { grep -c -P "\t$1\$" <<<"$rows"; }
    local caught missed timeout notests
    caught=$(count killed)
    missed=$(count survived)
    timeout=$(count timeout)
    notests=$(count "no tests")
    {
        echo "mutmut (omniadrc.link.session safety paths, omniadrc.scenario)"
        echo "  mutants_caught: $caught"
        echo "  mutants_missed: $missed"
        echo "  mutants_timeout: $timeout"
        echo "  mutants_untested: $notests (no selected test reaches the mutated function)"
        local viable=$((caught + missed + timeout + notests))
        [[ $viable -gt 0 ]] && echo "  caught_percent: $((100 * (caught + timeout) / viable))"
    } | tee "$OUT/summary-python.txt"
}

mutmut_survivors() {
    echo "## mutmut"
    echo
    echo "(\`cd out/mutants/python && ../../../.venv/bin/mutmut show NAME\` prints a mutant's diff)"
    echo
    local name status why
    while IFS=$'\t' read -r name status; do
        [[ "$status" == survived || "$status" == "no tests" ]] || continue
        why=$(reason_for "$name")
        if [[ -n "$why" ]]; then
            echo "- \`$name\` ($status): equivalent: $why"
        else
            echo "- \`$name\` ($status): not killed yet"
        fi
    done < <(mutmut_selected)
    echo
    # A mutant judged equivalent cannot be caught: if one was, the catching test failed for
    # another reason (a real-time test on a loaded machine), and its other verdicts are suspect.
    local first=true test
    while IFS=$'\t' read -r name status; do
        [[ "$status" == killed && -n "$(reason_for "$name")" ]] || continue
        if $first; then
            echo "Listed as equivalent but reported caught (check the test that failed):"
            echo
            first=false
        fi
        test=$(awk -F '\t' -v m="$name" '$1 == m { print $2 " (" $4 ")"; exit }' \
            "$OUT/mutmut-failures.tsv" 2>/dev/null)
        echo "- \`$name\`: ${test:-no failing test recorded}"
    done < <(mutmut_selected)
    $first || echo
}

# ---------------------------------------------------------------------------------- run
start=$SECONDS
rust_part() {
    protocol=omniadrc-protocol/src core=omniadrc-core/src
    run_cargo $protocol/cobs.rs $protocol/crc.rs $protocol/frame.rs $protocol/decoder.rs \
        $protocol/validate.rs $protocol/message.rs $protocol/schema.rs \
        $core/controller/mod.rs $core/controller/proposed.rs $core/controller/no_prediction.rs \
        $core/controller/state_predictor.rs $core/controller/sub_predictors.rs $core/supervisor/mod.rs
}
# The internal parts `_rust_run` and `_python_run` run one tool only (no report): `all` starts
# them side by side, each in a session of its own, so that both end with this script however
# it ends (an error, Ctrl-C, SIGTERM) with everything they started: cargo-mutants works on a
# copy of the tree and mutmut on out/mutants/python, so stopping them loses only the run.
case "$what" in
_rust_run) rust_part; exit 0 ;;
_python_run) run_mutmut; exit 0 ;;
esac
if [[ "$what" == rust || "$what" == all ]]; then
    command -v cargo-mutants >/dev/null 2>&1 || cargo install --locked cargo-mutants ||
        die "cannot install cargo-mutants (cargo install --locked cargo-mutants)"
fi
if [[ "$what" == all && -z "$serial" ]]; then
    pids=()
    stop_parts() {
        local pid
        for pid in "${pids[@]}"; do kill -TERM -- "-$pid" 2>/dev/null; done
        for pid in "${pids[@]}"; do wait "$pid" 2>/dev/null; done
    }
    trap stop_parts EXIT
    trap 'exit 130' INT
    trap 'exit 143' TERM
    setsid bash "$ROOT/scripts/mutants.sh" _rust_run &
    rust_pid=$!
    pids+=("$rust_pid")
    setsid bash "$ROOT/scripts/mutants.sh" _python_run &
    py_pid=$!
    pids+=("$py_pid")
    # `wait` returns when a signal arrives, so the traps run at once.
    wait "$py_pid" || exit $?
    say "mutmut done ($((SECONDS - start)) s)"
    wait "$rust_pid" || exit $?
    say "cargo-mutants done ($((SECONDS - start)) s)"
    pids=()
else
    if [[ "$what" == rust || "$what" == all ]]; then rust_part; fi
    if [[ "$what" == python || "$what" == all ]]; then run_mutmut; fi
fi
# `report`: the parts that have a latest run.
report_rust=false report_python=false
if [[ "$what" == rust || "$what" == all ]]; then report_rust=true; fi
if [[ "$what" == python || "$what" == all ]]; then report_python=true; fi
if [[ "$what" == report ]]; then
    [[ -d "$OUT/cargo/mutants.out" ]] && report_rust=true
    [[ -f "$OUT/mutmut-results.txt" ]] && report_python=true
    $report_rust || $report_python || die "no earlier run in $OUT to report"
fi
if $report_rust; then cargo_survivors >"$OUT/survivors-rust.md"; fi
if $report_python; then mutmut_survivors >"$OUT/survivors-python.md"; fi
# survivors.md and summary.txt gather the parts' latest runs (`rust` and `python` may run apart).
{
    echo "# Surviving mutants"
    echo
    echo "Written by \`make mutants\` ($(date -u +%Y-%m-%dT%H:%MZ))."
    echo "Equivalent mutants are listed in scripts/mutants-equivalent.txt with their reason."
    echo
    cat "$OUT"/survivors-rust.md "$OUT"/survivors-python.md 2>/dev/null
} >"$survivors"
if $report_rust; then cargo_figures; fi
if $report_python; then mutmut_figures; fi
cat "$OUT"/summary-rust.txt "$OUT"/summary-python.txt 2>/dev/null >"$OUT/summary.txt"
say "survivors: $survivors ($((SECONDS - start)) s)"
