"""What the emulated board says about a finished session, asked from outside the session's
bookkeeping: a raw heartbeat after the session, whose echo carries the board's state flags,
and the board's own telemetry for poses the host marked as corrupted.

Skipped, with the reason, only when QEMU or the emulator image is missing."""

from __future__ import annotations

import math
import time

import pytest

from conftest import EMULATOR_MISSING
from omniadrc import _native as n
from omniadrc.link.emulator import Emulator
from omniadrc.link.faults import parse_faults
from omniadrc.link.serial_link import SerialLink
from omniadrc.link.session import Session, StreamOptions
from omniadrc.link.sources import SimSource
from omniadrc.scenario import apply_overrides, load_scenario, validate_scenario

REASON = EMULATOR_MISSING
FLAGS = n.STATE_FLAGS
MARK_EVERY = 40


def board_flags(link: SerialLink, seq: int = 60_000, timeout: float = 3.0) -> int:
    """The board's state flags from its answer to a signed status request (no session
    involved), sent again every 0.25 s until answered (bytes written at once on a fresh
    connection to QEMU's port may be lost, as a host retries after opening a port)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        link.send({"type": "status_request", "seq": seq})
        retry = min(deadline, time.monotonic() + 0.25)
        while time.monotonic() < retry:
            for r in link.poll(0.05):
                if r.message["type"] == "status" and r.message["seq"] == seq:
                    return int(r.message["state_flags"])
    raise AssertionError("the board did not answer the status request")


class MarkingSession(Session):
    """A session whose record says every 40th trajectory pose was corrupted on the way while
    the frame went out intact: the board uses those poses, and the session must report
    exactly them as ``corrupted_used`` (the check that would catch a board using a corrupted
    frame, exercised without needing a board bug)."""

    marked: list[int]

    def send_pose(self, msg, phase):
        super().send_pose(msg, phase)
        if phase == "run" and msg["seq"] % MARK_EVERY == 0:
            self.marked = [*getattr(self, "marked", []), msg["seq"]]
            self.corrupted_seqs.add(msg["seq"])


@pytest.mark.skipif(REASON is not None, reason=REASON or "")
def test_after_a_session_the_board_is_disarmed_by_the_host_and_used_marked_poses_are_named():
    sc = validate_scenario(apply_overrides(load_scenario("paper-experiment"), tau=0.1,
                                           duration=1.5))
    with Emulator() as emu:
        link = SerialLink(emu.url, key=emu.key).open()
        try:
            before = board_flags(link, seq=59_999)
            # Before the session the board counts a CRC error and an unauthenticated (no
            # session yet) NaN pose.
            frame = bytearray(n.encode_host({"type": "heartbeat", "seq": 1, "host_time_us": 0}))
            frame[3] ^= 0x10
            link.write(bytes(frame))
            link.send({"type": "pose", "seq": 3, "host_time_us": 1,
                       "x": math.nan, "y": 0.0, "psi": 0.0, "valid": True})
            board_flags(link, seq=59_998)
            session = MarkingSession(
                link, SimSource(sc), sc, StreamOptions(status=False), parse_faults(""), None
            )
            wall = time.monotonic()
            result = session.run()
            wall = time.monotonic() - wall
            after = board_flags(link)
        finally:
            link.close()
    assert not before & FLAGS["armed"]
    # The board itself says it is disarmed, not running, and not by its link-loss rule: the
    # host's disarm reached it (a session that skipped it would leave it armed, or disarmed
    # 150 ms later with ``link_lost_disarmed``).
    assert not after & FLAGS["armed"], n.state_flag_names(after)
    assert not after & FLAGS["running"], n.state_flag_names(after)
    assert not after & FLAGS["link_lost_disarmed"], n.state_flag_names(after)
    assert after & FLAGS["configured"] and after & FLAGS["emulator"]
    names = [e["event"] for e in result.events]
    assert names.index("stopped") < names.index("disarmed")
    assert result.safety["board_disarmed_at_s"] is None
    # The board answered every marked pose while running (its telemetry names the pose and
    # says it ran a step), and the session reports exactly those as used although corrupted.
    answered = [
        seq for seq in session.marked
        if "telemetry" in session.replies.get(seq, {})
        and session.replies[seq]["telemetry"]["pose_seq"] == seq
        and session.replies[seq]["telemetry"]["state_flags"] & FLAGS["running"]
    ]
    assert len(session.marked) >= 300 // MARK_EVERY and answered == session.marked
    assert result.link["corrupted_used"] == session.marked
    assert result.link["missing_replies"] == 0
    # The link figures are the session's own: the board's counters since boot hold the errors
    # sent before it, the session's deltas do not.
    counters = session.last_telemetry["counters"]
    assert counters["crc_errors"] >= 1 and counters["unauthenticated_frames"] >= 1
    assert result.link["rejected"] == 0 and result.link["unauthenticated"] == 0
    # Round-trip times: one per answered pose, each shorter than the whole session.
    rtt = result.timing["rtt_ms"]
    assert rtt["n"] >= len(answered) and 0 < rtt["p50"] <= rtt["max"] < 1e3 * wall


@pytest.mark.skipif(REASON is not None, reason=REASON or "")
def test_the_poses_the_host_expects_answered_or_refused_are_what_the_board_did():
    """NaN, out-of-range, duplicated, reordered and occluded poses for 1.5 s: the board's counters
    (refused as stale, rejected by its gate) and its telemetry (one answer per accepted pose)
    match, one for one, what the session expected from each frame it sent."""
    sc = validate_scenario(apply_overrides(load_scenario("paper-experiment"), tau=0.1,
                                           duration=1.5))
    with Emulator() as emu:
        link = SerialLink(emu.url, key=emu.key).open()
        try:
            session = Session(
                link, SimSource(sc), sc, StreamOptions(status=False),
                parse_faults("nan=0.03,range=0.03,dup=0.06,reorder=0.06,occlude=0.04@0.8,seed=4"),
                None,
            )
            result = session.run()
        finally:
            link.close()
    link_ = result.link
    assert link_["bad_poses_sent"] > 5 and link_["duplicates_sent"] > 5 and link_["reordered"] > 5
    # the board's counters (telemetry) against the session's expectations
    # (a bad pose reordered behind a newer one is refused as stale instead)
    assert link_["rejected_poses"] == link_["expected_rejected_poses"] > 5
    assert link_["duplicates_refused"] == link_["expected_duplicates_refused"] > 0
    assert link_["duplicates_refused"] >= link_["duplicates_sent"]
    # every pose the host expected an answer to got exactly its telemetry, no other did (up to
    # the last answer: the hold poses of the shutdown may still be on their way)
    answered = {s for s, r in session.replies.items() if "telemetry" in r}
    expected = {s for s, r in session.replies.items() if r["verdict"] in ("measured", "occluded")}
    assert answered == {s for s in expected if s <= max(answered)}
    assert len(answered) > 250 and link_["missing_replies"] == 0
    assert result.counts["expected_replies"] == len(expected)
    assert link_["corrupted_used"] == [] and not result.metrics["diverged"]
