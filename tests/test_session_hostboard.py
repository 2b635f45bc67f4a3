"""The host session against the board's own logic in process (``hostboard://``), and the pure
functions it reports with, checked against values computed here by hand.

The board behind ``hostboard://NAME`` is the core's supervisor, the code the firmware runs: what
it did (armed, motors, refusals) is read from it, not from the session's bookkeeping. These
tests start in milliseconds, so they are also what mutation testing runs against the session
(``make mutants``)."""

from __future__ import annotations

import gc
import itertools
import json
import math
import os
import socket
import threading
import time

import numpy as np
import pytest

from omniadrc import _native as n
from omniadrc.link import keys, protocol_hostboard
from omniadrc.link.errors import BoardRefused, LinkError
from omniadrc.link.faults import parse_faults
from omniadrc.link.logfile import LogWriter
from omniadrc.link.serial_link import SerialLink
from omniadrc.link.session import Session, StreamOptions, realtime_metrics
from omniadrc.link.sources import RealtimeSource, Sample, SimSource
from omniadrc.scenario import apply_overrides, load_scenario, validate_scenario, with_mismatch

FLAGS = n.STATE_FLAGS
_names = itertools.count()
#: The pre-roll's healthy period for these sessions (s; ``--healthy`` on the command line),
#: shortened from the default second: these tests are about what comes after it, and the
#: in-process board answers at once.
PREROLL_S = 0.1
#: The command line's options for such a session.
QUICK = ("--no-status", "--healthy", str(PREROLL_S))


def scenario(duration: float = 0.5, tau: float = 0.1) -> dict:
    return validate_scenario(apply_overrides(load_scenario("paper-experiment"), tau=tau,
                                             duration=duration))


@pytest.fixture
def keyed_board(tmp_path):
    """(URL, key bytes, native board) of a fresh keyed in-process board."""
    path = keys.generate(tmp_path / "link.key")
    url = f"hostboard://t{next(_names)}?key={path}"
    return url, keys.load(path), protocol_hostboard.board(url)


class StillRobot(RealtimeSource):
    """A live pose source for these tests: the robot standing at the origin, one sample every
    ``sample_time`` s of the monotonic clock (what a motion-capture system delivers)."""

    name = "still"

    def __init__(self, sample_time: float) -> None:
        super().__init__()
        self.sample_time = sample_time
        self._next: float | None = None

    def next_sample(self) -> Sample:
        now = self.clock()
        if self._next is None:
            self._next = now
        if self._next > now:
            time.sleep(self._next - now)
        t, self._next = self._next, self._next + self.sample_time
        self.samples += 1
        return Sample(t, 0.0, 0.0, 0.0, True)


def still_session(url, key, faults, duration=0.5):
    """(open link, session) of a real-time session with the robot standing still, under
    ``faults``, not yet run."""
    sc = scenario(duration=duration)
    link = SerialLink(url, key=key).open()
    session = Session(link, StillRobot(sc["run"]["sample_time"]), sc,
                      StreamOptions(status=False, healthy_s=PREROLL_S), parse_faults(faults), None)
    return link, session


def live_session(keyed_board, faults, duration=1.0):
    """A real-time session of ``duration`` s with the robot standing still, under ``faults``;
    (result, session, native board)."""
    url, key, board = keyed_board
    link, session = still_session(url, key, faults, duration)
    try:
        result = session.run()
    finally:
        link.close()
    return result, session, board


def open_session(url, key, sc, log=None, **options):
    link = SerialLink(url, key=key).open()
    opts = StreamOptions(status=False, healthy_s=PREROLL_S, **options)
    return link, Session(link, SimSource(sc), sc, opts, parse_faults(""), log)


# -- a whole session ------------------------------------------------------------------------


def test_a_lockstep_session_matches_simulate_and_leaves_the_board_disarmed(keyed_board, tmp_path):
    url, key, board = keyed_board
    sc = scenario(duration=1.0)
    log_path = tmp_path / "run.jsonl"
    log = LogWriter(str(log_path))
    link, session = open_session(url, key, sc, log)
    try:
        result = session.run()
    finally:
        link.close()
        log.close()
    sim = n.simulate(sc)["metrics"]
    for axis in ("x", "y", "psi"):
        assert result.metrics["rmse"][axis] == pytest.approx(sim["rmse"][axis], rel=1e-3)
        # the command effort of the board's own commands (its telemetry), as simulate's
        assert result.metrics["effort"][axis] == pytest.approx(sim["effort"][axis], rel=1e-3)
    assert sim["effort"]["x"] > 0.0
    assert result.metrics["delay_estimate"] is None  # no estimation in the scenario
    # The board itself is disarmed, its motors off, no trajectory running, and it ran the
    # 200 steps of the run.
    assert not board.armed and not board.motors_enabled and not board.running
    assert board.motor_duties == [0.0, 0.0, 0.0]
    names = [e["event"] for e in result.events]
    assert names.index("stopped") < names.index("disarmed")
    # Every command is logged as sent ("tx" with the message), numbered 1, 2, 3, ... and each
    # acknowledged once: nothing owed at the end.
    records = [json.loads(line) for line in log_path.read_text().splitlines()]
    sent = [r["msg"] for r in records if r.get("kind") == "tx"]
    assert sent[0]["type"] == "hello"
    sent = [m for m in sent if "cmd_seq" in m]
    assert [m["type"] for m in sent] == ["set_config", "arm", "start_trajectory", "stop",
                                         "disarm"]
    assert [m["cmd_seq"] for m in sent] == [1, 2, 3, 4, 5]
    assert result.link["acks_lost"] == 0
    assert session.acks_owed == {1: 1, 2: 1, 3: 1, 4: 1, 5: 1}
    assert all(session.acks_received.get(k) == 1 for k in session.acks_owed)
    # In lockstep a pose is a step: while the stop's ack comes, no pose is sent (a live
    # session keeps the link alive with hold poses instead).
    i_stop = next(i for i, r in enumerate(records)
                  if r.get("kind") == "tx" and r["msg"]["type"] == "stop")
    i_ack = next(i for i, r in enumerate(records) if i > i_stop and r.get("kind") == "rx"
                 and r["msg"]["type"] == "ack" and r["msg"]["cmd_seq"] == 4)
    assert [r for r in records[i_stop:i_ack] if r.get("kind") == "pose"] == []


def test_two_sessions_in_a_row_on_one_board(keyed_board):
    url, key, board = keyed_board
    sc = scenario(duration=0.3)
    for _ in range(2):
        link, session = open_session(url, key, sc)
        try:
            result = session.run()
        finally:
            link.close()
        assert result.metrics["horizon_s"] == pytest.approx(0.3)
        assert not board.armed


def test_a_session_built_on_one_thread_runs_on_another(keyed_board):
    """The native objects (the in-process board, the simulated world) move between threads:
    a session set up on the main thread and run on a worker, as a GUI or a server would,
    gives the same run as on the main thread, and the board is read back from the main one."""
    url, key, board = keyed_board
    sc = scenario(duration=0.3)
    link, session = open_session(url, key, sc)
    outcome: dict = {}

    def work():
        try:
            outcome["result"] = session.run()
        except BaseException as exc:  # reported on the main thread below
            outcome["error"] = exc
        finally:
            link.close()

    worker = threading.Thread(target=work)
    worker.start()
    worker.join(timeout=60)
    assert not worker.is_alive()
    assert "error" not in outcome, outcome.get("error")
    link, same = open_session(url, key, sc)
    try:
        ref = same.run()
    finally:
        link.close()
    assert outcome["result"].metrics["rmse"] == ref.metrics["rmse"]
    assert outcome["result"].metrics["horizon_s"] == pytest.approx(0.3)
    assert not board.armed


# -- commands and their acknowledgements ----------------------------------------------------


def test_a_refused_command_raises_with_the_command_and_the_boards_reason(keyed_board):
    url, key, board = keyed_board
    link, session = open_session(url, key, scenario())
    try:
        session.open_session()
        with pytest.raises(BoardRefused) as info:
            session.command("arm")  # never configured
    finally:
        link.close()
    assert info.value.command == "arm"
    assert info.value.reason == "not configured"
    assert str(info.value) == "the board refused arm: not configured"
    assert not board.armed


def test_cmd_seq_counts_up_by_one_and_wraps_at_16_bits(keyed_board):
    url, key, _ = keyed_board
    link, session = open_session(url, key, scenario())
    try:
        session.open_session()
        session.cmd_seq = 65534
        seqs = []
        for _ in range(3):
            with pytest.raises(BoardRefused):
                session.command("stop")  # nothing runs: refused, but acknowledged
            seqs.append(session.cmd_seq)
    finally:
        link.close()
    assert seqs == [65535, 0, 1]
    assert session.acks_owed == {65535: 1, 0: 1, 1: 1}


class SilentPeer:
    """A TCP port that accepts and reads but never answers (a board that hangs)."""

    def __init__(self) -> None:
        self.server = socket.socket()
        self.server.bind(("127.0.0.1", 0))
        self.server.listen(1)
        self.url = f"socket://127.0.0.1:{self.server.getsockname()[1]}"
        self.received = bytearray()
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self) -> None:
        conn, _ = self.server.accept()
        with conn:
            while data := conn.recv(4096):
                self.received += data

    def close(self) -> None:
        self.server.close()


def test_no_acknowledgement_is_a_link_error_naming_the_tries():
    peer = SilentPeer()
    sc = scenario()
    link = SerialLink(peer.url, key=bytes(range(32))).open()
    opts = StreamOptions(status=False, healthy_s=PREROLL_S, ack_retries=3, ack_timeout=0.0125)
    session = Session(link, SimSource(sc), sc, opts, parse_faults(""), None)
    try:
        started = time.monotonic()
        with pytest.raises(LinkError) as info:
            session.command("disarm")
        # three tries of 12.5 ms: the wait per try is the timeout, not more (generous bound
        # for a loaded machine; a wait of a second per try would take 3 s)
        assert time.monotonic() - started < 2.0
        # The shutdown reports the same failure as an event, then raises it.
        session.armed_by_host = True
        with pytest.raises(LinkError):
            session.shutdown()
    finally:
        link.close()
        peer.close()
    assert str(info.value) == (
        f"no acknowledgement of disarm after 3 tries (12 ms each) on {peer.url}"
    )
    failed = [e for e in session.events if e["event"] == "shutdown_failed"]
    assert len(failed) == 1
    assert failed[0]["detail"].startswith("no acknowledgement of disarm after 3 tries")
    assert session.acks_owed[1] == 3  # the three tries of the first command, each owed


def test_stop_refused_is_an_event_with_the_boards_reason(keyed_board):
    url, key, _ = keyed_board
    link, session = open_session(url, key, scenario())
    try:
        session.open_session()
        # The host believes the board runs (its last telemetry says so); the board does not.
        session.last_telemetry = {"state_flags": FLAGS["running"]}
        session._stop_if_running()
        session.last_telemetry = {"state_flags": 0}
        session._stop_if_running()  # not running: nothing sent
    finally:
        link.close()
    refused = [e for e in session.events if e["event"] == "stop_refused"]
    assert [e["detail"] for e in refused] == ["no trajectory running"]
    assert list(session.acks_owed) == [1]


# -- what the session computes from the board's answers -------------------------------------


def test_live_metrics_are_the_board_estimate_against_the_reference_by_hand():
    sc = scenario()
    ts = 0.005
    from omniadrc.link.session import _reference_of

    reference = _reference_of(sc)
    replies = {}
    # 8 running steps, given out of order; first half off by (+0.01, -0.02, +0.03 rad), second
    # half by (+0.04, 0, -0.01); the heading offset is given 2π away (wrapped back).
    offsets = {k: (0.01, -0.02, 0.03) if k < 4 else (0.04, 0.0, -0.01) for k in range(8)}
    for seq, k in enumerate([3, 0, 7, 1, 6, 2, 5, 4], start=10):
        ref, _ = reference.sample(k * ts)
        dx, dy, dpsi = offsets[k]
        est = [ref[0] + dx, ref[1] + dy, ref[2] + dpsi + 2 * math.pi]
        # the board's command: a ramp of 1 mm/s per step in x (0.2 m/s²), ψ alternating
        # between 0 and 0.01 rad/s (2 rad/s²)
        command = [0.001 * k, 0.0, 0.01 * (k % 2)]
        replies[seq] = {"verdict": "measured", "telemetry": {
            "state_flags": FLAGS["running"], "step": k, "estimate": est, "command": command}}
    # not running, and unanswered: neither counts
    replies[30] = {"verdict": "measured", "telemetry": {"state_flags": 0, "step": 9,
                                                        "estimate": [9.0, 9.0, 9.0],
                                                        "command": [5.0, 5.0, 5.0]}}
    replies[31] = {"verdict": "measured"}
    m = realtime_metrics(replies, {}, sc, ts)
    for key in ("effort", "effort_steady"):
        assert m[key]["x"] == pytest.approx(0.2, rel=1e-9)
        assert m[key]["y"] == 0.0
        assert m[key]["psi"] == pytest.approx(2.0, rel=1e-9)
    assert m["steps"] == 8 and m["horizon_s"] == pytest.approx(8 * ts)
    assert m["diverged"] is False and m["divergence_time"] is None
    assert m["error_of"] == "board estimate"
    rms = lambda a, b: math.sqrt((4 * a * a + 4 * b * b) / 8)  # noqa: E731
    assert m["rmse"]["x"] == pytest.approx(rms(0.01, 0.04), abs=1e-6)
    assert m["rmse"]["y"] == pytest.approx(rms(-0.02, 0.0), abs=1e-6)
    assert m["rmse"]["psi"] == pytest.approx(rms(0.03, -0.01), abs=1e-6)
    assert m["peak"]["x"] == pytest.approx(0.04, abs=1e-6)
    # the steady window is the second half (steps 4..7)
    assert m["rmse_steady"]["x"] == pytest.approx(0.04, abs=1e-6)
    assert m["rmse_steady"]["y"] == pytest.approx(0.0, abs=1e-6)
    assert m["peak_steady"]["psi"] == pytest.approx(0.01, abs=1e-6)
    assert m["iae"]["x"] == pytest.approx((4 * 0.01 + 4 * 0.04) * ts, rel=1e-3)
    assert m["iae_steady"]["y"] == pytest.approx(0.0, abs=1e-9)
    # two steps: the steady window holds one
    two = {}
    for seq, (k, dx) in enumerate([(0, 0.02), (1, 0.05)], start=1):
        ref = np.asarray(reference.sample(k * ts)[0], dtype=float)
        two[seq] = {"verdict": "measured", "telemetry": {
            "state_flags": FLAGS["running"], "step": k, "estimate": list(ref + [dx, 0, 0]),
            "command": [0.0, 0.003 * k, 0.0]}}
    m2 = realtime_metrics(two, {}, sc, ts)
    assert m2["steps"] == 2 and m2["rmse_steady"]["x"] == pytest.approx(0.05, abs=1e-6)
    assert m2["effort"]["y"] == m2["effort_steady"]["y"] == pytest.approx(0.6)
    # a step answered twice counts once; a step without an answer breaks the series
    gap = {seq: {"verdict": "measured", "telemetry": {
        "state_flags": FLAGS["running"], "step": k, "estimate": [0.0, 0.0, 0.0],
        "command": [0.001 * k, 0.0, 0.0]}} for seq, k in enumerate([0, 1, 1, 3, 4], start=1)}
    m3 = realtime_metrics(gap, {}, sc, ts)
    assert m3["effort"]["x"] == pytest.approx(0.2)  # the pairs (0, 1) and (3, 4) only
    # telemetry of every other step: no pair, no effort (not a zero)
    sparse = {seq: {"verdict": "measured", "telemetry": {
        "state_flags": FLAGS["running"], "step": k, "estimate": [0.0, 0.0, 0.0],
        "command": [0.001 * k, 0.0, 0.0]}} for seq, k in enumerate([0, 2, 4, 6], start=1)}
    m4 = realtime_metrics(sparse, {}, sc, ts)
    assert m4["effort"] is None and m4["effort_steady"] is None and m4["steps"] == 4


def test_live_metrics_without_a_running_step_are_empty_not_zero():
    m = realtime_metrics({1: {"verdict": "measured"}}, {}, scenario(), 0.005)
    assert set(m) == {"rmse", "iae", "peak", "rmse_steady", "diverged", "divergence_time",
                      "horizon_s", "steps"}
    for key in ("rmse", "iae", "peak", "rmse_steady"):
        assert set(m[key]) == {"x", "y", "psi"}
        assert all(math.isnan(v) for v in m[key].values())
    assert m["diverged"] is False and m["divergence_time"] is None
    assert m["horizon_s"] == 0.0 and m["steps"] == 0


# -- scenario helpers the session and the sweeps use ----------------------------------------


def test_the_mismatch_override_is_applied_after_the_delay():
    base = load_scenario("paper-experiment")
    s = apply_overrides(base, tau=0.2, mismatch=0.3)
    assert s["controller"]["delay"] == pytest.approx(0.2)
    assert s["plant"]["delay"] == {"kind": "constant", "value": pytest.approx(0.26)}
    with pytest.raises(ValueError, match="mismatch must be a number > -1"):
        apply_overrides(base, mismatch=-1.0)


def test_with_mismatch_sets_the_plant_delay_and_keeps_the_controllers():
    base = load_scenario("paper-experiment")
    base = apply_overrides(base, tau=0.2)
    s = with_mismatch(base, 0.5)
    assert s["plant"]["delay"] == {"kind": "constant", "value": pytest.approx(0.3)}
    assert s["controller"] == base["controller"]
    assert base.get("plant", {}).get("delay") is None  # the input is not changed
    jitter = {"kind": "jitter", "nominal": 0.2, "spread": 0.01, "seed": 3}
    base["plant"] = {**base.get("plant", {}), "delay": jitter}
    s = with_mismatch(base, -0.25)
    assert s["plant"]["delay"] == {**jitter, "nominal": pytest.approx(0.15)}
    assert base["plant"]["delay"] == jitter  # the input is not changed
    for bad in (-1.0, -2, "0.1", None):
        with pytest.raises(ValueError, match="mismatch must be a number > -1"):
            with_mismatch(base, bad)
    assert with_mismatch(base, 0.5, tau=0.4)["plant"]["delay"]["nominal"] == pytest.approx(0.6)


def test_a_mismatch_is_against_tau_when_the_controller_starts_from_a_guess():
    """Learning the delay from a guess, the plant's delay is τ (1 + m) for the τ asked for,
    not the guess's; the controller starts from the guess (on the sample grid)."""
    base = load_scenario("paper-experiment")
    s = apply_overrides(base, tau=0.5, estimate_delay=True, tau_guess=0.3, mismatch=0.2)
    assert s["plant"]["delay"] == {"kind": "constant", "value": pytest.approx(0.6)}
    assert s["controller"]["delay"] == pytest.approx(0.3)
    assert s["controller"]["delay_estimation"]["initial"] == pytest.approx(0.3)
    # Without a guess it starts from the file's delay (0.1 s), and the plant's is still
    # τ (1 + m); with the delay fixed the controller's delay is τ.
    s = apply_overrides(base, tau=0.5, estimate_delay=True, mismatch=-0.2)
    assert s["plant"]["delay"] == {"kind": "constant", "value": pytest.approx(0.4)}
    assert s["controller"]["delay"] == pytest.approx(0.1)
    s = apply_overrides(base, tau=0.5, mismatch=-0.2)
    assert s["plant"]["delay"] == {"kind": "constant", "value": pytest.approx(0.4)}
    assert s["controller"]["delay"] == pytest.approx(0.5)
    # Learning without a τ asked for: the mismatch is against the controller's (the file's).
    s = apply_overrides(base, estimate_delay=True, mismatch=0.2)
    assert s["plant"]["delay"] == {"kind": "constant", "value": pytest.approx(0.12)}


def test_load_scenario_reads_names_and_paths_and_names_each_problem(tmp_path, monkeypatch):
    """A shipped name, a path (by its .toml suffix, a separator, or because it exists), and the
    exact error of each problem."""
    import tomllib

    from omniadrc.scenario import scenario_names

    shipped = load_scenario("paper-experiment")
    text = n.builtin_scenario_text("paper-experiment")
    assert shipped == tomllib.loads(text) and shipped["reference"]
    plain = tmp_path / "mine"  # no suffix: a path because it exists
    plain.write_text(text)
    monkeypatch.chdir(tmp_path)
    assert load_scenario("mine") == shipped
    assert load_scenario(plain) == shipped
    names = ", ".join(scenario_names())
    with pytest.raises(ValueError) as e:
        load_scenario("no-such-scenario")
    assert str(e.value) == (
        f"unknown scenario 'no-such-scenario': not a file, and not one of {names}")
    for missing in ("gone.toml", f"sub{os.sep}gone"):
        with pytest.raises(ValueError) as e:
            load_scenario(missing)
        assert str(e.value) == f"scenario file {missing!r} does not exist"
    (tmp_path / "dir.toml").mkdir()
    with pytest.raises(ValueError, match=r"^scenario file 'dir.toml' does not exist$"):
        load_scenario("dir.toml")
    (tmp_path / "broken.toml").write_text("[observer\n")
    with pytest.raises(ValueError, match=r"^broken.toml: invalid TOML: "):
        load_scenario("broken.toml")
    (tmp_path / "latin.toml").write_bytes(b"name = '\xe9'\n")
    with pytest.raises(ValueError, match=r"^latin.toml: invalid TOML: "):
        load_scenario("latin.toml")


def test_predictor_and_start_overrides_land_in_their_tables():
    base = load_scenario("paper-experiment")
    assert base["predictor"]["mode"] == "taylor"
    s = apply_overrides(base, predictor="auto")
    assert s["predictor"] == {"mode": "auto"}
    s = apply_overrides(base, predictor_terms=2, predictor_filter=30.0,
                        predictor_outer_filter=8.0)
    assert s["predictor"]["mode"] == "fixed"
    assert (s["predictor"]["terms"], s["predictor"]["filter"],
            s["predictor"]["outer_filter"]) == (2, 30.0, 8.0)
    s = apply_overrides(base, error_prediction="in-flight")
    assert s["controller"] == {**base["controller"], "error_prediction": "in-flight"}
    s = apply_overrides(base, command_filter=40.0)
    assert s["controller"] == {**base["controller"], "command_filter": 40.0}
    assert "command_filter" not in apply_overrides(base)["controller"]
    s = apply_overrides(base, predictor_oscillator=0.8)
    assert s["predictor"] == {**base["predictor"], "oscillator": 0.8}
    s = apply_overrides(base, start="blend")
    assert s["start"]["reference"] == "blend"
    # an override of one table leaves the others as they were
    assert apply_overrides(base, start="curve")["predictor"] == base["predictor"]


def test_a_blackout_on_the_in_process_board_zeroes_at_48_and_disarms_at_148_ms(keyed_board):
    """The board's safety reports, on the host's clock carried by time-only frames: the same
    exact figures as on the emulated chip, and the board itself ends disarmed by its rule."""
    url, key, board = keyed_board
    sc = scenario(duration=2.0)
    link = SerialLink(url, key=key).open()
    session = Session(link, SimSource(sc), sc, StreamOptions(status=False, healthy_s=PREROLL_S),
                      parse_faults("blackout=0.4@1"), None)
    try:
        result = session.run()
    finally:
        link.close()
    (blackout,) = result.safety["blackouts"]
    assert blackout["armed_at_start"] and blackout["measured_by"] == "safety_report"
    assert blackout["zero_command_ms"] == 48.0 and blackout["disarm_ms"] == 148.0
    assert blackout["stayed_disarmed"]
    assert result.safety["board_disarmed_at_s"] is not None
    reports = session.safety_reports
    assert [bool(r["state_flags"] & FLAGS["armed"]) for r in reports] == [True, False]
    assert all(r["applied"] == [0.0, 0.0, 0.0] for r in reports)
    assert not board.armed and not board.motors_enabled


def test_estimate_delay_overrides_split_the_plants_delay_from_the_guess():
    base = load_scenario("paper-experiment")
    s = apply_overrides(base, estimate_delay=True, tau=0.5, tau_guess=0.25)
    assert s["plant"]["delay"] == {"kind": "constant", "value": 0.5}
    assert s["controller"]["delay"] == pytest.approx(0.25)
    assert s["controller"]["delay_estimation"]["initial"] == 0.25
    # a guess off the sample grid: the controller's delay is the nearest whole sample
    s = apply_overrides(base, estimate_delay=True, tau=0.5, tau_guess=0.2512)
    assert s["controller"]["delay"] == pytest.approx(0.25)
    assert s["controller"]["delay_estimation"]["initial"] == 0.2512
    jitter = {"kind": "jitter", "nominal": 0.2, "spread": 0.01, "seed": 3}
    s = apply_overrides({**base, "plant": {"delay": jitter}}, estimate_delay=True, tau=0.4)
    assert s["plant"]["delay"] == {**jitter, "nominal": 0.4}
    # the file's own estimation settings stay; only the guess is set
    unknown = load_scenario("unknown-delay")
    s = apply_overrides(unknown, estimate_delay=True, tau=0.5, tau_guess=0.3)
    mine = unknown["controller"]["delay_estimation"]
    assert s["controller"]["delay_estimation"] == {**mine, "initial": 0.3}
    assert mine["probe_amplitude"] == 0.02 and mine["min"] == 0.05
    # a plant without delay is allowed (the boundary of the rule below)
    s = apply_overrides(base, estimate_delay=True, tau=0.0)
    assert s["plant"]["delay"] == {"kind": "constant", "value": 0.0}
    for bad in (-0.1, math.nan, math.inf):
        with pytest.raises(ValueError, match="tau must be a finite number of seconds >= 0"):
            apply_overrides(base, estimate_delay=True, tau=bad)
    with pytest.raises(ValueError, match=r"^--tau-guess needs --estimate-delay \(or "
                       r"\[controller.delay_estimation\]\)$"):
        apply_overrides(base, tau_guess=0.3)
    # without --tau-guess the guess is the file's initial, else its controller.delay, else 0
    later = {**unknown, "controller": {**unknown["controller"], "delay": 0.4}}
    s = apply_overrides(later, estimate_delay=True, tau=0.5)
    assert s["controller"]["delay_estimation"]["initial"] == mine["initial"] == 0.25
    assert s["controller"]["delay"] == pytest.approx(0.25)
    s = apply_overrides(base, estimate_delay=True)
    assert s["controller"]["delay_estimation"]["initial"] == base["controller"]["delay"]
    no_delay = {**base, "controller": {k: v for k, v in base["controller"].items()
                                       if k != "delay"}}
    s = apply_overrides(no_delay, estimate_delay=True)
    assert s["controller"]["delay"] == 0.0 and s["controller"]["delay_estimation"]["initial"] == 0.0
    # the guess is put on the scenario's own sample grid (0.005 s when the file gives none)
    coarse = {**base, "run": {**base["run"], "sample_time": 0.01}}
    s = apply_overrides(coarse, estimate_delay=True, tau_guess=0.2562)
    assert s["controller"]["delay"] == pytest.approx(0.26)
    no_ts = {**base, "run": {k: v for k, v in base["run"].items() if k != "sample_time"}}
    s = apply_overrides(no_ts, estimate_delay=True, tau_guess=0.2562)
    assert s["controller"]["delay"] == pytest.approx(0.255)
    with pytest.raises(ValueError, match="tau_guess must be a finite number of seconds"):
        apply_overrides(base, estimate_delay=True, tau_guess=-1.0)
    # without the option, --tau is the delay of both, as always
    s = apply_overrides(base, tau=0.3)
    assert s["controller"]["delay"] == pytest.approx(0.3)
    assert s["controller"].get("delay_estimation") is None


def test_with_mismatch_of_a_scenario_without_a_delay_is_zero():
    s = with_mismatch({"controller": {}}, 0.5)
    assert s["plant"]["delay"] == {"kind": "constant", "value": 0.0}


@pytest.mark.parametrize("with_view", [False, True])
def test_an_answer_to_a_pose_the_session_never_sent_is_recorded_as_unexpected(
    keyed_board, tmp_path, with_view
):
    """Another writer on the port (or a board answering what it should not): its answer is
    kept, marked ``unexpected``, and the session goes on (with a live view too: the answer
    has no round trip to show)."""
    url, key, _ = keyed_board
    link, session = open_session(url, key, scenario())
    if with_view:
        pytest.importorskip("rerun", reason="pip install 'omniadrc[viz]'")
        from omniadrc import view
        sc = session.scenario
        rec = view.Recording("unexpected", view=False, rrd=str(tmp_path / "u.rrd"),
                             stream=True, path=view.reference_path(sc))
        session.view = view.LiveView(rec, sc, truth=False)
    try:
        session.open_session()
        seq = 4242
        link.send({"type": "pose", "seq": seq, "host_time_us": 10**9, "x": 0.5, "y": 0.0,
                   "psi": 0.0, "valid": True})
        for _ in range(20):
            session.poll(0.01)
            if seq in session.replies:
                break
    finally:
        link.close()
    rec = session.replies[seq]
    assert rec["verdict"] == "unexpected"
    assert rec["telemetry"]["pose_seq"] == seq
    assert session.rtt == []  # no round trip for a pose this session never timed
    if with_view:
        session.view.close()
        assert session.view.failed is None


def test_a_blackout_past_the_end_still_ends_with_the_hosts_disarm(keyed_board):
    """The faults act during the run only: the stop and the disarm after it go through."""
    url, key, board = keyed_board
    sc = scenario(duration=1.0)
    link = SerialLink(url, key=key).open()
    session = Session(link, SimSource(sc), sc, StreamOptions(status=False, healthy_s=PREROLL_S),
                      parse_faults("blackout=5@0.5"), None)
    try:
        result = session.run()
    finally:
        link.close()
    names = [e["event"] for e in result.events]
    assert "disarmed" in names and "shutdown_failed" not in names
    assert not board.armed


class InterruptedShutdown(Session):
    """A second Ctrl-C arrives while the shutdown waits for the disarm's acknowledgement
    (the hold pose it sends meanwhile is where the wait runs)."""

    def _keep_alive_pose(self) -> None:
        if self.disarm_requested and any(
            e["event"] == "stopped" for e in self.events
        ):
            raise KeyboardInterrupt
        super()._keep_alive_pose()


def test_a_second_ctrl_c_during_the_shutdown_still_disarms_the_board(keyed_board):
    url, key, board = keyed_board
    sc = scenario(duration=0.5)
    link = SerialLink(url, key=key).open()
    session = InterruptedShutdown(link, SimSource(sc), sc,
                                  StreamOptions(status=False, healthy_s=PREROLL_S),
                                  parse_faults(""), None)
    try:
        with pytest.raises(KeyboardInterrupt):
            session.run()
    finally:
        link.close()
    (interrupted,) = [e for e in session.events if e["event"] == "shutdown_interrupted"]
    assert interrupted["detail"] == "stop and disarm sent, not acknowledged"
    assert "disarmed" not in [e["event"] for e in session.events]
    # sent straight to the link, unacknowledged: the board took them all the same
    assert not board.armed and not board.running and not board.motors_enabled


def test_stream_to_the_in_process_board_records_the_view(tmp_path):
    pytest.importorskip("rerun", reason="pip install 'omniadrc[viz]'")
    from conftest import run_cli
    from test_view import LINK, SERIES, _scalars, read_rrd

    key = keys.generate(tmp_path / "k")
    rrd = tmp_path / "s.rrd"
    r = run_cli(["stream", "--port", f"hostboard://v{next(_names)}?key={key}", "--key", str(key),
                 "--source", "sim", "--duration", "0.5", *QUICK, "--json",
                 "--rrd", str(rrd)])
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    rows, _ = read_rrd(rrd)
    for entity in (*SERIES, *LINK):
        assert len(rows[entity]["values"]) == out["steps"] == 100, entity
    rtt = _scalars(rows["series/link/rtt_ms"]["values"])
    assert np.all(rtt > 0) and np.all(rtt < 1e3)
    assert _scalars(rows["series/link/missing_replies"]["values"]).max() == 0


def test_a_blackout_streamed_with_the_view_records_the_boards_reports(tmp_path):
    """A blackout streamed with the view: the board's safety reports (zero command at 48 ms,
    disarm at 148 ms) pass the view's telemetry hook without breaking the stream, and the
    recording shows them and the board's own disarm as events."""
    pytest.importorskip("rerun", reason="pip install 'omniadrc[viz]'")
    from conftest import run_cli
    from test_view import _scalars, read_rrd

    key = keys.generate(tmp_path / "k")
    rrd = tmp_path / "b.rrd"
    r = run_cli(["stream", "--port", f"hostboard://b{next(_names)}?key={key}", "--key", str(key),
                 "--source", "sim", "--duration", "2", *QUICK, "--json",
                 "--faults", "blackout=0.4@1", "--rrd", str(rrd)])
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    (blackout,) = out["safety"]["blackouts"]
    assert blackout["zero_command_ms"] == 48.0 and blackout["disarm_ms"] == 148.0
    rows, _ = read_rrd(rrd)
    missing = _scalars(rows["series/link/missing_replies"]["values"])
    assert 0 < len(missing) <= out["steps"]
    events = [v[0] for v in rows["events"]["values"]]
    reports = [e for e in events if e.startswith("safety_report:")]
    assert reports == ["safety_report: zero command, 48.0 ms after the last valid pose",
                       "safety_report: disarmed, 148.0 ms after the last valid pose"], events
    assert any(e.startswith("board_disarmed:") for e in events), events


def test_bad_poses_and_duplicates_are_refused_as_the_host_expects(keyed_board):
    """Faults on the way: the board refuses each bad pose in its gate and each duplicate or
    reordered frame as a replay, exactly as the host's copy of the rules (the core's decoder
    and gate over the frames sent) expects, and uses none of them."""
    url, key, _ = keyed_board
    sc = scenario(duration=2.0)
    link = SerialLink(url, key=key).open()
    session = Session(link, SimSource(sc), sc, StreamOptions(status=False, healthy_s=PREROLL_S),
                      parse_faults("nan=0.03,range=0.03,dup=0.05,reorder=0.05,seed=4"), None)
    try:
        result = session.run()
    finally:
        link.close()
    lk = result.link
    assert lk["bad_poses_sent"] > 5 and lk["duplicates_sent"] > 5 and lk["reordered"] > 5
    assert lk["rejected_poses"] == lk["expected_rejected_poses"] > 0
    assert lk["unauthenticated"] == lk["expected_unauthenticated"] > 0
    assert lk["duplicates_refused"] == lk["expected_duplicates_refused"]
    assert lk["corrupted_used"] == []


class CaptureStampedStillRobot(StillRobot):
    """:class:`StillRobot` whose samples carry their capture time, ``lag`` s before they reach
    the host (a motion-capture system that stamps its frames)."""

    def __init__(self, sample_time: float, lag: float) -> None:
        super().__init__(sample_time)
        self.lag = lag

    def next_sample(self) -> Sample:
        s = super().next_sample()
        return Sample(s.t - self.lag, s.x, s.y, s.psi, s.valid)


def test_run_poses_older_than_the_last_hold_pose_are_refused_as_the_host_expects(keyed_board):
    """The hold poses before the run carry the host's clock; the run's poses the source's
    stamps, here 30 ms older. So the run's first poses are older than the last hold pose: the
    board's gate refuses each as stale (older), the host's copy of the gate expects exactly
    those, and the run goes on with the next ones (the robot is never left without a pose for
    the board's 48 ms)."""
    url, key, board = keyed_board
    sc = scenario(duration=1.0)
    link = SerialLink(url, key=key).open()
    session = Session(link, CaptureStampedStillRobot(sc["run"]["sample_time"], 0.03), sc,
                      StreamOptions(status=False, healthy_s=PREROLL_S), parse_faults(""), None)
    try:
        result = session.run()
    finally:
        link.close()
    lk = result.link
    # About 30 ms of poses, 6 at 5 ms (more if the host fell behind as the run began).
    assert 3 <= lk["duplicates_refused"] == lk["expected_duplicates_refused"] <= 40
    assert lk["unauthenticated"] == lk["expected_unauthenticated"] == 0
    assert lk["rejected_poses"] == lk["expected_rejected_poses"] == 0
    events = [e["event"] for e in session.events]
    assert "board_disarmed" not in events and session.safety_reports == []
    assert "disarmed" in events
    assert not board.armed and not board.motors_enabled


# -- garbage collection during a real-time session ----------------------------------------


class CollectingRobot(StillRobot):
    """The still robot, whose source runs a full garbage collection in the session's loop
    once, 0.3 s into the trajectory (as the interpreter does on its own when the allocations
    since the last one pass its threshold); ``collect_s`` is how long that took."""

    def __init__(self, sample_time: float) -> None:
        super().__init__(sample_time)
        self.collect_s: float | None = None
        self.started_at: float | None = None

    def next_sample(self) -> Sample:
        sample = super().next_sample()
        if self.started_at is None:
            self.started_at = sample.t
        elif self.collect_s is None and sample.t - self.started_at > 0.3:
            t0 = time.perf_counter()
            gc.collect()
            self.collect_s = time.perf_counter() - t0
        return sample


def test_a_full_collection_of_a_large_heap_does_not_stall_a_real_time_session(keyed_board):
    """A heap whose full collection takes longer than the board's 150 ms to disarm a silent
    host (built here until it does: lists referring to each other, as a long-lived process
    accumulates). The session freezes what exists when it starts, so the collection in its
    loop scans only what the session allocated: fast, the board never disarms itself, and
    the objects are unfrozen again afterwards (unless the process had frozen some itself)."""
    heap: list[list] = []
    previous: list = []
    for _ in range(16):  # at most 8 million lists
        heap.extend([previous] * 8 for _ in range(500_000))
        t0 = time.perf_counter()
        gc.collect()
        full = time.perf_counter() - t0
        if full > 0.3:
            break
    assert full > 0.3, f"a full collection of {len(heap)} lists took only {full:.3f} s"
    url, key, _ = keyed_board
    sc = scenario(duration=0.8)
    source = CollectingRobot(sc["run"]["sample_time"])
    link = SerialLink(url, key=key).open()
    session = Session(link, source, sc, StreamOptions(status=False, healthy_s=PREROLL_S),
                      parse_faults(""), None)
    before = gc.get_freeze_count()
    try:
        result = session.run()
    finally:
        link.close()
    if before == 0:
        assert gc.get_freeze_count() == 0  # unfrozen again
    else:  # the process had frozen objects of its own (mutmut's workers do): left frozen
        assert gc.get_freeze_count() >= before
    events = [e["event"] for e in session.events]
    assert source.collect_s is not None and source.collect_s < 0.05, source.collect_s
    assert "board_disarmed" not in events and "disarmed" in events, events
    assert result.safety["board_disarmed_at_s"] is None
    del heap


# -- faults on what the board sends (live sessions, on the wall clock) ------------------------


def test_a_slow_return_path_still_ends_with_the_hosts_disarm(keyed_board):
    """Every frame from the board 200 ms late: the link still gets healthy (answers to poses
    sent up to 0.5 s ago count), and while each command waits for its late ack the host keeps
    sending hold poses, so the board never hears 150 ms of silence and never disarms itself:
    no safety report at all, and the board disarmed by the host's command."""
    result, session, board = live_session(keyed_board, "rx-delay=0.2")
    events = [e["event"] for e in session.events]
    assert events[:5] == ["session", "link_healthy", "configured", "armed", "started"]
    assert "stopped" in events and "disarmed" in events
    assert "board_disarmed" not in events
    assert session.safety_reports == []
    assert result.safety["board_disarmed_at_s"] is None
    assert result.link["acks_lost"] == 0
    # the delay is real: every answer comes 200 ms or more after its pose
    assert result.timing["rtt_ms"]["p50"] >= 200.0
    # held back over the whole session, more than those of the trajectory alone
    assert result.link["faults"]["rx_delayed"] > result.link["faults"]["rx_frames"] > 0
    assert not board.armed and not board.motors_enabled


def test_a_whole_link_outage_is_measured_from_the_first_answers_after_it(keyed_board):
    """Nothing either way for 0.4 s: the board zeroes and disarms on its own, and its safety
    reports are lost with the rest. The host measures both from the first pose answers after
    the outage (an upper bound, on the poses' timestamps): at least 48 / 148 ms, and no
    more than the outage plus a few answer periods."""
    result, session, board = live_session(
        keyed_board, "blackout=0.4@0.3,rx-blackout=0.4@0.3", duration=1.2
    )
    assert session.safety_reports == []
    assert result.link["faults"]["rx_blackout_frames"] > 0
    (b,) = result.safety["blackouts"]
    assert b["armed_at_start"] and b["measured_by"] == "pose_reply"
    assert b["clock"] in ("host_timestamps", "board_timer")
    assert 48.0 <= b["zero_command_ms"] <= b["disarm_ms"]
    assert 148.0 <= b["disarm_ms"] <= 400.0 + 150.0
    assert b["stayed_disarmed"]
    assert "board_disarmed" in [e["event"] for e in session.events]
    assert not board.armed and not board.motors_enabled


def test_a_lost_share_of_the_boards_frames_is_counted_and_the_session_ends_cleanly(keyed_board):
    result, session, board = live_session(keyed_board, "rx-drop=0.3,seed=4")
    f = result.link["faults"]
    assert 0.15 * f["rx_frames"] < f["rx_dropped"] < 0.45 * f["rx_frames"]
    # commands are retried until their ack gets through; the run ends with the host's disarm
    assert "disarmed" in [e["event"] for e in session.events]
    assert not board.armed


def test_faults_on_the_boards_frames_are_refused_for_a_lockstep_session(keyed_board):
    url, key, _ = keyed_board
    sc = scenario()
    link = SerialLink(url, key=key).open()
    try:
        with pytest.raises(ValueError, match=r"rx-delay=0.1\]: .*need a live source"):
            Session(link, SimSource(sc), sc, StreamOptions(status=False, healthy_s=PREROLL_S),
                    parse_faults("rx-delay=0.1"), None)
    finally:
        link.close()
    from conftest import run_cli

    r = run_cli(["stream", "--port", url, "--source", "sim", "--duration", "0.5",
                 *QUICK, "--faults", "rx-drop=0.1"])
    assert r.returncode != 0 and "need a live source" in r.stderr


def test_a_poll_returns_when_a_delayed_frame_is_due_not_at_its_timeout(keyed_board):
    """With ``rx-delay`` nothing else arrives while the echo is held: the poll wakes for it
    (after the delay, long before the 5 s timeout) and hands it to the session."""
    url, key, _ = keyed_board
    link, session = still_session(url, key, "rx-delay=0.2")
    try:
        session.open_session()
        seq = session.send_heartbeat()
        start = time.monotonic()
        session.poll(5.0)
        took = time.monotonic() - start
    finally:
        link.close()
    assert session.hb_echoed == seq
    assert 0.19 <= took < 2.5  # the delay, not the timeout
    assert session.hb_rtt[-1] >= 0.2


def test_the_pre_rolls_answer_window_counts_recent_poses_only(keyed_board):
    """``_answered_since``: an answer to a pose sent within the window (the newest, the
    oldest in it, the very first pose), not to one sent before it, and no answer is no
    answer; a pose the gate refuses (no reply owed) is skipped."""
    url, key, _ = keyed_board
    link, session = still_session(url, key, "")
    link.close()
    answered = {"verdict": "measured", "telemetry": {}}
    owed = {"verdict": "measured"}
    session.seq = 5
    session.tx_time = {1: 9.0, 2: 9.2, 3: 10.0, 4: 10.1, 5: 10.2}
    session.replies = {1: dict(answered), 2: dict(owed), 3: dict(owed), 5: dict(owed)}
    assert not session._answered_since(9.5)  # only pose 1, sent before the window, answered
    assert session._answered_since(8.5)  # pose 1 inside the window
    session.replies[3] = dict(answered)  # the oldest in the window; pose 4 has no reply
    assert session._answered_since(9.5) and session._answered_since(10.0)
    assert not session._answered_since(10.05)
    session.replies[3] = dict(owed)
    session.replies[4] = dict(answered)  # one before the newest
    assert session._answered_since(10.05) and not session._answered_since(10.15)
    session.seq, session.tx_time, session.replies = 1, {1: 10.0}, {1: dict(answered)}
    assert session._answered_since(9.9)  # the very first pose counts
    session.replies = {1: dict(owed)}
    assert not session._answered_since(9.9)
    session.seq, session.tx_time, session.replies = 0, {}, {}
    assert not session._answered_since(0.0)
