"""The wire protocol through the Python bindings: the core's Rust codec, round trips, error
types, the streaming decoder's resynchronisation, the pose gate, and fuzzing (hypothesis)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from omniadrc import _native as n

POSE = {"type": "pose", "seq": 7, "host_time_us": 123456, "x": 0.5, "y": -0.25, "psi": 1.5,
        "valid": True}
# Values exact in f32, so that the round trip is exact.
CONFIG = {
    "delay_samples": 40, "extended_states": 5, "discretization": "exact",
    "controller": "proposed", "predictor_stages": 0, "sample_time": 0.00390625, "damping": 1.0,
    "natural_frequency": 2.0, "extra_pole": 20.0, "tracking_gain": [1.0, 1.5, 2.0],
    "max_vx": 0.375, "max_vy": 0.375, "max_w": 3.5, "max_wheel_speed": 0.0,
    "wheel_radius": 0.03125, "base_radius": 0.15625, "wheel_angle": 0.5, "speed_kp": 0.0,
    "speed_ki": 0.0, "speed_ff": 0.125, "telemetry_divider": 1, "delay_estimation": None,
    "stage_gain": [3.0, 3.0, 3.0], "error_prediction": "exponential", "blend_start": None,
    "command_filter": 0.0,
    "predictor": {"terms": [6, 6, 6], "filter_bandwidth": [0.0, 0.0, 0.0],
                  "outer_bandwidth": [0.0, 0.0, 0.0], "oscillator": 0.0},
}
#: The v6 and v7 settings with values everywhere: stage gain, a filtered predictor, the
#: in-flight error prediction, a blended start and a command filter (all exactly
#: representable in f32).
V7 = {"stage_gain": [2.0, 2.5, 4.0], "error_prediction": "in-flight", "command_filter": 40.0,
      "predictor": {"terms": [2, 3, 1], "filter_bandwidth": [5.0, 6.0, 7.0],
                    "outer_bandwidth": [0.5, 0.0, 0.25], "oscillator": 0.75},
      "blend_start": {"duration": 4.0, "max_speed": 0.375, "max_acceleration": 0.25,
                      "max_turn_rate": 1.25, "max_angular_acceleration": 2.5}}
ESTIMATION = {"initial": 0.25, "min": 0.0625, "max": 1.25, "window": 1.0, "max_rate": 0.5,
              "min_confidence": 0.75, "probe_amplitude": 0.015625}
HOST_MESSAGES = [
    POSE,
    {**POSE, "valid": False, "seq": 8},
    {"type": "heartbeat", "seq": 4_000_000_000, "host_time_us": 2**63 + 5},
    {"type": "hello", "host_nonce": 0x0123_4567_89AB_CDEF, "virtual_time": False},
    {"type": "hello", "host_nonce": 1, "virtual_time": True},
    {"type": "status_request", "seq": 2**32 - 1},
    {"type": "arm", "cmd_seq": 1},
    {"type": "disarm", "cmd_seq": 65535},
    {"type": "stop", "cmd_seq": 3},
    {"type": "set_config", "cmd_seq": 9, "config": CONFIG},
    {"type": "set_config", "cmd_seq": 9, "config": {**CONFIG, "delay_estimation": ESTIMATION}},
    {"type": "set_config", "cmd_seq": 9, "config": {**CONFIG, **V7}},
    {"type": "start_trajectory", "cmd_seq": 2, "start_time_us": 0,
     "trajectory": {"kind": "paper_experiment"}, "initial_estimate": None},
    {"type": "start_trajectory", "cmd_seq": 2, "start_time_us": 5,
     "trajectory": {"kind": "constant", "x": 1.0, "y": 2.0, "psi": 0.5},
     "initial_estimate": [0.5, 0.0, 0.25]},
    {"type": "start_trajectory", "cmd_seq": 2, "start_time_us": 5,
     "trajectory": {"kind": "lissajous", "cx": 0.0, "cy": 0.5, "ax": 1.0, "ay": 0.5,
                    "wx": 0.25, "wy": 0.5, "phx": 0.0, "phy": 1.0, "heading": "tangent"},
     "initial_estimate": None},
    {"type": "start_trajectory", "cmd_seq": 2, "start_time_us": 5,
     "trajectory": {"kind": "lissajous", "cx": 0.0, "cy": 0.5, "ax": 1.0, "ay": 0.5,
                    "wx": 0.25, "wy": 0.5, "phx": 0.0, "phy": 1.0, "heading": 0.75},
     "initial_estimate": None},
]
TELEMETRY = {
    "type": "telemetry", "pose_seq": 11, "step": 10, "board_time_us": 99,
    "estimate": [0.5, 0.25, 0.125], "predicted_disturbance": [0.0, 0.0, 0.5],
    "command_unsaturated": [0.5, 0.0, 0.0], "command": [0.375, 0.0, 0.0],
    "applied": [0.25, 0.0, 0.0], "wheel_speeds": [1.0, 2.0, 3.0],
    "state_flags": n.STATE_FLAGS["armed"] | n.STATE_FLAGS["running"],
    "counters": {"crc_errors": 1, "decode_errors": 2, "rejected_poses": 3, "stale_poses": 4,
                 "dropped_bytes": 5, "tx_dropped": 6, "unauthenticated_frames": 7},
    "step_cost": 4321, "delay_estimate": 0.375, "delay_confidence": 0.5,
}
BOARD_MESSAGES = [
    TELEMETRY,
    {"type": "heartbeat_echo", "seq": 5, "board_time_us": 2**40, "state_flags": 3},
    {"type": "ack", "cmd_seq": 9, "accepted": True, "reason": "ok"},
    {"type": "ack", "cmd_seq": 9, "accepted": False, "reason": "link_down"},
    {"type": "ack", "cmd_seq": 9, "accepted": False, "reason": "cmd_seq_reused"},
    {"type": "session", "host_nonce": 7, "boot_nonce": 2**64 - 1, "accepted": False,
     "reason": "session_busy", "state_flags": 1, "session": 3, "tag": 2**64 - 2},
    {"type": "status", "seq": 3, "board_time_us": 2**50, "state_flags": 2, "session_nonce": 7,
     "boot_nonce": 9, "sessions": 1, "counters": TELEMETRY["counters"],
     "last_safety_event": None},
    {"type": "status", "seq": 3, "board_time_us": 2**50, "state_flags": 2, "session_nonce": 0,
     "boot_nonce": 9, "sessions": 0, "counters": TELEMETRY["counters"],
     "last_safety_event": {"kind": "zero_command", "since_valid_us": 48000}},
]


@pytest.mark.parametrize("message", HOST_MESSAGES, ids=lambda m: m["type"])
def test_host_messages_round_trip(message):
    frame = n.encode_host(message)
    assert frame.endswith(b"\x00") and b"\x00" not in frame[:-1]
    assert len(frame) <= n.MAX_FRAME
    assert n.decode_host(frame) == message
    assert n.decode_host(frame[:-1]) == message  # the delimiter is optional


@pytest.mark.parametrize("message", BOARD_MESSAGES, ids=lambda m: m["type"])
def test_board_messages_round_trip(message):
    frame = n.encode_board(message)
    assert n.decode_board(frame) == message
    assert len(frame) == n.MESSAGE_BODY_LEN[message["type"]] + 8


def test_frame_sizes_match_the_documented_table():
    # host frames carry the 12-byte authentication trailer (counter, tag)
    assert len(n.encode_host(POSE)) == 45
    assert len(n.encode_board(TELEMETRY)) == 138
    assert len(n.encode_host({"type": "heartbeat", "seq": 1, "host_time_us": 2})) == 32
    assert len(n.encode_host({"type": "set_config", "cmd_seq": 1, "config": CONFIG})) == 195
    assert n.PROTOCOL_VERSION == 7 and n.MAX_FRAME == 195


def test_nan_and_infinity_are_carried_for_the_board_to_reject():
    frame = n.encode_host({**POSE, "x": math.nan, "psi": -math.inf})
    back = n.decode_host(frame)
    assert math.isnan(back["x"]) and back["psi"] == -math.inf


def test_a_frame_of_the_other_direction_is_refused_with_the_core_text():
    with pytest.raises(ValueError, match="unknown message type 0x01"):
        n.decode_board(n.encode_host(POSE))


def test_a_flipped_bit_is_a_crc_or_framing_error():
    frame = bytearray(n.encode_host(POSE))
    frame[10] ^= 0x04
    with pytest.raises(ValueError, match="CRC mismatch|bad frame"):
        n.decode_host(bytes(frame))


@pytest.mark.parametrize(
    ("message", "error", "text"),
    [
        ({"type": "pose", "seq": 1}, ValueError, "missing field"),
        ({**POSE, "extra": 1}, ValueError, "unknown field"),
        ({**POSE, "seq": -1}, ValueError, "0..=4294967295"),
        ({**POSE, "seq": 2**32}, ValueError, "0..=4294967295"),
        ({**POSE, "x": "1"}, TypeError, "must be a float"),
        ({**POSE, "valid": 1}, TypeError, "must be a bool"),
        ({**POSE, "seq": True}, TypeError, "must be an int"),
        ({"type": "launch"}, ValueError, "unknown host message type"),
        ("pose", TypeError, "must be a dict"),
        ({"type": "set_config", "cmd_seq": 1, "config": {**CONFIG, "controller": "pid"}},
         ValueError, "controller"),
        ({"type": "set_config", "cmd_seq": 1, "config": {**CONFIG, "tracking_gain": [1, 2]}},
         ValueError, "3 components"),
        ({"type": "set_config", "cmd_seq": 1,
          "config": {**CONFIG, "delay_estimation": {**ESTIMATION, "oracle": True}}},
         ValueError, "config.delay_estimation: unknown field"),
        ({"type": "set_config", "cmd_seq": 1,
          "config": {**CONFIG, "delay_estimation": {"initial": 0.25}}},
         ValueError, r"delay_estimation: missing field \"min\""),
        ({"type": "set_config", "cmd_seq": 1, "config": {**CONFIG, "error_prediction": "pid"}},
         ValueError, "error_prediction"),
        ({"type": "set_config", "cmd_seq": 1,
          "config": {**CONFIG, "predictor": {**V7["predictor"], "terms": [1, 2]}}},
         ValueError, r"field \"terms\" must have 3 components"),
        ({"type": "set_config", "cmd_seq": 1,
          "config": {**CONFIG, "predictor": {**V7["predictor"], "terms": [1, 2, 300]}}},
         ValueError, r"field \"terms\" must hold ints in 0..=255"),
        ({"type": "set_config", "cmd_seq": 1,
          "config": {**CONFIG, "blend_start": {"duration": 4.0}}},
         ValueError, r"blend_start: missing field \"max_speed\""),
    ],
)
def test_bad_message_dicts_name_the_problem(message, error, text):
    with pytest.raises(error, match=text):
        n.encode_host(message)


def test_frame_decoder_resynchronises_after_garbage_and_counts():
    d = n.FrameDecoder("host")
    good = n.encode_host(POSE)
    broken = bytearray(good)
    broken[5] ^= 0xFF
    stream = b"\x13\x37garbage" + bytes(broken) + good[:7]
    first = d.feed(stream)
    assert [m["type"] for m in first] == ["error"]
    second = d.feed(good[7:] + good)
    assert second == [POSE, POSE]
    c = d.counters
    assert c["frames"] == 2 and c["crc_errors"] + c["decode_errors"] == 1
    assert c["dropped_bytes"] > 0


def test_frame_decoder_in_board_direction_and_reset():
    d = n.FrameDecoder()
    assert d.direction == "board"
    frame = n.encode_board(TELEMETRY)
    assert d.feed(frame[:20]) == [] and d.in_frame
    d.reset()
    assert d.feed(frame) == [TELEMETRY]
    with pytest.raises(ValueError):
        n.FrameDecoder("sideways")


def test_garbage_before_a_command_is_an_untrusted_error_and_the_command_decodes():
    start = {"type": "start_trajectory", "cmd_seq": 77, "start_time_us": 0,
             "trajectory": {"kind": "paper_experiment"}, "initial_estimate": None}
    out = n.FrameDecoder("host").feed(b"\x02\x01\x00" + n.encode_host(start))
    assert out[0]["type"] == "error" and out[0]["cmd_seq"] is None
    assert out[1] == start


def test_pose_gate_is_the_boards_rule():
    g = n.PoseGate()
    assert g.check(POSE) == "measured"
    assert g.check(POSE) == "duplicate"
    assert g.check({**POSE, "seq": 6}) == "older"
    assert g.check({**POSE, "seq": 9, "x": math.nan}) == "non_finite"
    assert g.check({**POSE, "seq": 9, "x": 1e4}) == "out_of_range"
    assert g.check({**POSE, "seq": 9, "valid": False, "x": math.nan}) == "occluded"
    assert g.last == (9, POSE["host_time_us"])
    g.reset()
    assert g.last is None


def test_state_flag_names():
    flags = n.STATE_FLAGS["armed"] | n.STATE_FLAGS["link_lost_disarmed"] | 0x8000
    assert n.state_flag_names(flags) == ["armed", "link_lost_disarmed", "insecure"]
    assert set(n.ACK_REASONS) == set(n.ACK_REASON_TEXT)


# -- fuzzing ---------------------------------------------------------------------------------

f32s = st.floats(width=32, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_fuzz_decode_accepts_only_canonical_frames(data):
    """Random bytes: rejected with ValueError, unless they are exactly the frame of the
    message they decode to (a CRC-valid frame by chance), which must then re-encode to them."""
    for decode, encode in ((n.decode_host, n.encode_host), (n.decode_board, n.encode_board)):
        try:
            message = decode(data)
        except ValueError:
            continue
        assert encode(message) in (data, data + b"\x00"), message


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(range(len(HOST_MESSAGES) + len(BOARD_MESSAGES))), st.data())
def test_a_corrupted_frame_is_always_rejected(index, data):
    """Any valid frame with one bit flipped, one byte dropped or one byte inserted (before the
    delimiter) must be rejected: the CRC and the framing see every such change."""
    if index < len(HOST_MESSAGES):
        message, encode, decode = HOST_MESSAGES[index], n.encode_host, n.decode_host
    else:
        message, encode, decode = BOARD_MESSAGES[index - len(HOST_MESSAGES)], n.encode_board, \
            n.decode_board
    frame = bytearray(encode(message))
    body = len(frame) - 1  # the trailing 0x00 delimiter stays
    where = data.draw(st.integers(0, body - 1))
    how = data.draw(st.sampled_from(["flip", "drop", "insert"]))
    if how == "flip":
        frame[where] ^= 1 << data.draw(st.integers(0, 7))
    elif how == "drop":
        del frame[where]
    else:
        frame.insert(where, data.draw(st.integers(1, 255)))
    with pytest.raises(ValueError):
        decode(bytes(frame))


@settings(max_examples=200, deadline=None)
@given(st.lists(st.binary(max_size=200), max_size=8))
def test_fuzz_frame_decoder_never_raises_and_counts(chunks):
    for direction in ("host", "board"):
        d = n.FrameDecoder(direction)
        out = []
        for c in chunks:
            out += d.feed(c)
        errors = sum(1 for m in out if m["type"] == "error")
        counters = d.counters
        assert counters["frames"] >= len(out) - errors
        assert counters["crc_errors"] + counters["decode_errors"] == errors


@settings(max_examples=200, deadline=None)
@given(
    st.integers(0, 2**32 - 1), st.integers(0, 2**64 - 1), f32s, f32s, f32s, st.booleans(),
    st.binary(max_size=40),
)
def test_fuzz_pose_round_trip_in_a_noisy_stream(seq, time_us, x, y, psi, valid, noise):
    pose = {"type": "pose", "seq": seq, "host_time_us": time_us, "x": x, "y": y, "psi": psi,
            "valid": valid}
    frame = n.encode_host(pose)
    assert n.decode_host(frame) == pose
    out = n.FrameDecoder("host").feed(noise + b"\x00" + frame)
    assert out[-1] == pose


values = st.one_of(
    st.none(), st.booleans(), st.integers(-(2**70), 2**70), st.floats(), st.text(max_size=5),
    st.lists(st.floats(), max_size=4),
)


#: Host and board message kinds, each with its fields and the check a value must pass.
def _uint(bits):
    return lambda v: isinstance(v, int) and not isinstance(v, bool) and 0 <= v < 2**bits


def _number(v):
    return isinstance(v, int | float) and not isinstance(v, bool)


FIELDS = {
    "host": {
        "pose": {"seq": _uint(32), "host_time_us": _uint(64), "x": _number, "y": _number,
                 "psi": _number, "valid": lambda v: isinstance(v, bool)},
        "heartbeat": {"seq": _uint(32)},
        "arm": {"cmd_seq": _uint(16)},
        "set_config": {"cmd_seq": _uint(16), "config": lambda v: False},  # never a dict here
        "start_trajectory": {"cmd_seq": _uint(16), "trajectory": lambda v: False},
    },
    "board": {
        "ack": {"cmd_seq": _uint(16), "accepted": lambda v: isinstance(v, bool),
                "reason": lambda v: v in n.ACK_REASONS},
    },
}


@settings(max_examples=400, deadline=None)
@given(
    st.sampled_from(["pose", "arm", "heartbeat", "set_config", "start_trajectory", "telemetry",
                     "ack", "bogus"]),
    st.dictionaries(st.sampled_from(["seq", "cmd_seq", "host_time_us", "x", "y", "psi", "valid",
                                     "config", "trajectory", "reason", "accepted"]), values),
)
def test_fuzz_encode_accepts_exactly_the_well_formed_messages(kind, fields):
    """A message is encoded if and only if its type belongs to that direction, it has exactly
    that type's fields and each value has the field's type and range; then it decodes back to
    itself (numbers through f32). Otherwise ValueError or TypeError, never another error."""
    message = {"type": kind, **fields}
    for direction, encode, decode in (("host", n.encode_host, n.decode_host),
                                      ("board", n.encode_board, n.decode_board)):
        spec = FIELDS[direction].get(kind)
        well_formed = (
            spec is not None and set(fields) == set(spec)
            and all(check(fields[k]) for k, check in spec.items())
        )
        try:
            frame = encode(message)
        except (ValueError, TypeError):
            assert not well_formed, message
            continue
        assert well_formed, message
        back = decode(frame)
        assert set(back) == set(message)
        for key, value in message.items():
            if isinstance(value, float):
                f32 = float(np.float32(value))
                assert back[key] == f32 or (math.isnan(f32) and math.isnan(back[key])), key
            else:
                assert back[key] == value, key
