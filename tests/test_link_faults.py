"""Fault specifications (``--faults``) and the injector, checked with the core's decoder."""

from __future__ import annotations

import math

import pytest

from omniadrc import _native as n
from omniadrc.link.faults import FaultInjector, Window, check_receive_side, parse_faults
from omniadrc.link.serial_link import Received

POSE = {"type": "pose", "seq": 1, "host_time_us": 0, "x": 0.5, "y": 0.0, "psi": 0.0,
        "valid": True}


def test_parse_full_spec():
    s = parse_faults("flip=1e-3, drop=0.01,dup=0.02,reorder=0.03,garbage=0.1:8,truncate=0.04,"
                     "nan=0.05,inf=0.06,range=0.07,blackout=2.0@10,blackout=1@20,occlude=0.1@5,"
                     "seed=3")
    assert (s.flip, s.drop, s.duplicate, s.reorder) == (1e-3, 0.01, 0.02, 0.03)
    assert (s.garbage, s.garbage_len, s.truncate) == (0.1, 8, 0.04)
    assert (s.nan, s.inf, s.out_of_range, s.seed) == (0.05, 0.06, 0.07, 3)
    assert s.blackouts == (Window(2.0, 10.0), Window(1.0, 20.0))
    assert s.occlusions == (Window(0.1, 5.0),)
    assert s.active and not parse_faults("").active
    assert not s.receive_side


def test_parse_the_faults_on_what_the_board_sends():
    s = parse_faults("rx-drop=0.2, rx-blackout=0.5@3, rx-blackout=0.1@1, rx-delay=0.25")
    assert (s.rx_drop, s.rx_delay) == (0.2, 0.25)
    assert s.rx_blackouts == (Window(0.1, 1.0), Window(0.5, 3.0))  # in time order
    assert s.receive_side and s.active
    assert s.blackouts == () and s.drop == 0.0
    for one in ("rx-drop=0.1", "rx-blackout=1@2", "rx-delay=0.01"):
        assert parse_faults(one).receive_side and parse_faults(one).active
    # a delay of zero is no fault
    assert not parse_faults("rx-delay=0").active
    assert parse_faults("rx-blackout=1@2").to_dict()["rx_blackouts"] == [
        {"duration": 1.0, "start": 2.0}
    ]


@pytest.mark.parametrize(
    ("spec", "text"),
    [
        ("flip", "expected NAME=VALUE"),
        ("flip=", "expected NAME=VALUE"),
        ("wobble=0.1", "unknown fault 'wobble'"),
        ("flip=abc", "not a number"),
        ("drop=1.5", "probability must be in"),
        ("drop=-0.1", "probability must be in"),
        ("flip=nan", "must be finite"),
        ("drop=0.1,drop=0.2", "given twice"),
        ("dup=0.1,duplicate=0.2", "given twice"),
        ("blackout=2", "DURATION@START"),
        ("blackout=0@3", "duration must be > 0"),
        ("blackout=1@-3", "start must be >= 0"),
        ("blackout=2@1,blackout=1@2", "overlap"),
        ("garbage=0.1:x", "not an integer"),
        ("garbage=0.1:0", "1..1024"),
        ("seed=-1", "must be >= 0"),
        ("seed=1.5", "not an integer"),
        ("rx-drop=2", "probability must be in"),
        ("rx-drop=0.1,rx-drop=0.2", "given twice"),
        ("rx-delay=1.5", r"rx-delay=1.5: the delay must be in 0 … 1 s"),
        ("rx-delay=-0.1", "the delay must be in"),
        ("rx-delay=soon", "not a number"),
        ("rx-delay=0.1,rx-delay=0.2", "given twice"),
        ("rx-blackout=1", "DURATION@START"),
        ("rx-blackout=1@1,rx-blackout=1@1.5", "rx-blackout windows overlap"),
    ],
)
def test_parse_errors_name_the_item(spec, text):
    with pytest.raises(ValueError, match=text):
        parse_faults(spec)


def _frames(count):
    return [n.encode_host({**POSE, "seq": i + 1, "host_time_us": i}) for i in range(count)]


def test_injector_is_off_until_enabled_and_deterministic():
    spec = parse_faults("flip=0.01,dup=0.1,reorder=0.1,garbage=0.05,truncate=0.05,seed=5")
    frames = _frames(300)
    off = FaultInjector(spec)
    assert b"".join(off.process(f, 0.0).data for f in frames) == b"".join(frames)

    def run():
        inj = FaultInjector(spec)
        inj.enabled = True
        return b"".join(inj.process(f, 0.0).data for f in frames) + inj.flush(), inj.counters

    a, ca = run()
    b, cb = run()
    assert a == b and ca == cb


def test_corrupted_frames_never_decode_and_the_rest_do():
    spec = parse_faults("flip=2e-3,truncate=0.02,garbage=0.02,seed=1")
    inj = FaultInjector(spec)
    inj.enabled = True
    shadow = n.FrameDecoder("host")
    decoded = []
    for f in _frames(3000):
        decoded += [m for m in shadow.feed(inj.process(f, 0.0).data) if m["type"] == "pose"]
    c = inj.counters
    assert c.corrupted > 50 and c.flipped_bits > 0 and c.truncated > 0 and c.garbage_bursts > 0
    # every decoded pose is one that was sent, unaltered
    assert all(m == {**POSE, "seq": m["seq"], "host_time_us": m["seq"] - 1} for m in decoded)
    # each corruption costs at most two frames (a hit delimiter merges one more)
    assert 3000 - 2 * c.corrupted <= len(decoded) <= 3000 - c.corrupted
    errors = shadow.counters["crc_errors"] + shadow.counters["decode_errors"]
    assert errors >= c.corrupted * 0.9


def test_flip_rate_is_per_byte():
    inj = FaultInjector(parse_faults("flip=1e-3,seed=2"))
    inj.enabled = True
    frames = _frames(6000)
    for f in frames:
        inj.process(f, 0.0)
    expected = 1e-3 * sum(len(f) for f in frames)
    assert abs(inj.counters.flipped_bits - expected) < 4 * math.sqrt(expected)


def test_duplicate_reorder_drop_and_blackout():
    inj = FaultInjector(parse_faults("blackout=1@2"))
    inj.enabled = True
    assert inj.process(b"x\x00", 1.99).chunks == [b"x\x00"]
    assert inj.process(b"x\x00", 2.0).chunks == [] and inj.in_blackout(2.5)
    assert inj.process(b"x\x00", 3.0).chunks == [b"x\x00"]
    assert inj.counters.blackout_frames == 1

    inj = FaultInjector(parse_faults("reorder=1"))
    inj.enabled = True
    assert inj.process(b"a\x00", 0).chunks == []
    assert inj.process(b"b\x00", 0).chunks == [b"b\x00", b"a\x00"]
    inj = FaultInjector(parse_faults("dup=1"))
    inj.enabled = True
    assert inj.process(b"a\x00", 0).chunks == [b"a\x00", b"a\x00"]
    inj = FaultInjector(parse_faults("drop=1"))
    inj.enabled = True
    assert inj.process(b"a\x00", 0).chunks == [] and inj.counters.dropped == 1


def test_pose_faults_and_occlusion():
    inj = FaultInjector(parse_faults("nan=1,occlude=0.1@1"))
    inj.enabled = True
    bad, tags = inj.mutate_pose(POSE, 0.5)
    assert tags and sum(math.isnan(bad[k]) for k in ("x", "y", "psi")) == 1
    occluded, tags = inj.mutate_pose(POSE, 1.05)
    assert tags == ["occluded"] and occluded["valid"] is False
    assert POSE["valid"] is True  # the original is not modified
    assert n.PoseGate().check(bad) == "non_finite"


def _received(count, t0=10.0, dt=0.01):
    return [Received(t0 + i * dt, {"type": "telemetry", "pose_seq": i}) for i in range(count)]


def test_what_the_board_sends_is_lost_only_while_the_faults_act():
    inj = FaultInjector(parse_faults("rx-drop=1"))
    items = _received(5)
    assert inj.receive(items, 0.0, 10.0) == items  # not enabled: all of it
    inj.enabled = True
    assert inj.receive(items, 0.0, 10.0) == []
    c = inj.counters
    assert (c.rx_frames, c.rx_dropped, c.rx_blackout_frames, c.rx_delayed) == (5, 5, 0, 0)

    inj = FaultInjector(parse_faults("rx-blackout=0.5@2"))
    inj.enabled = True
    assert inj.receive(items, 1.99, 0.0) == items
    assert inj.receive(items, 2.0, 0.0) == [] and inj.receive(items, 2.49, 0.0) == []
    assert inj.receive(items, 2.5, 0.0) == items
    assert inj.counters.rx_blackout_frames == 10 and inj.counters.rx_dropped == 0


def test_a_drop_probability_loses_that_share_and_leaves_the_host_side_draws_alone():
    frames = _frames(200)
    spec = "drop=0.3,flip=0.01,reorder=0.1,seed=9"

    def host_side(inj):
        inj.enabled = True
        return b"".join(inj.process(f, 0.0).data for f in frames)

    plain = FaultInjector(parse_faults(spec))
    both = FaultInjector(parse_faults(spec + ",rx-drop=0.25"))
    both.enabled = True
    kept = sum(len(both.receive(_received(1), 0.0, 0.0)) for _ in range(4000))
    assert abs(kept - 3000) < 4 * math.sqrt(4000 * 0.25 * 0.75)
    # the board → host draws come from their own generator
    assert host_side(plain) == host_side(both)


def test_a_delay_holds_each_frame_its_time_in_order_whatever_the_faults_state():
    inj = FaultInjector(parse_faults("rx-delay=0.2"))
    items = _received(3)  # read at 10.00, 10.01, 10.02
    assert inj.receive(items[:2], 0.0, 10.01) == []
    assert inj.next_release() == pytest.approx(10.2)
    assert inj.receive(items[2:], 0.0, 10.02) == []
    assert inj.release(10.19) == []
    got = inj.release(10.215)
    assert [r.message["pose_seq"] for r in got] == [0, 1]
    assert [r.t for r in got] == pytest.approx([10.2, 10.21])  # received when delivered
    assert inj.next_release() == pytest.approx(10.22)
    assert [r.message["pose_seq"] for r in inj.receive([], 0.0, 10.3)] == [2]
    assert inj.next_release() is None and inj.counters.rx_delayed == 3
    # due at its time exactly, not one instant later
    inj.receive([Received(20.0, {"type": "ack"})], 0.0, 20.0)
    due = inj.next_release()
    assert [r.message["type"] for r in inj.release(due)] == ["ack"]


def test_faults_on_what_the_board_sends_are_refused_in_lockstep():
    check_receive_side(parse_faults("drop=0.5,blackout=1@1"), lockstep=True)
    check_receive_side(parse_faults("rx-drop=0.5"), lockstep=False)
    for spec in ("rx-drop=0.5", "rx-blackout=1@1", "rx-delay=0.1"):
        with pytest.raises(ValueError) as refused:
            check_receive_side(parse_faults(spec), lockstep=True)
        assert str(refused.value) == (
            f"faults [{spec}]: rx-drop, rx-blackout and rx-delay need a live source "
            "(--source mocap, vicon, or replay at --replay-speed > 0): in lockstep the "
            "simulated robot moves by the board's answers, so losing or delaying them would "
            "change the robot, not just the link"
        )
