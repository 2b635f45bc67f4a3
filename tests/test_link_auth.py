"""Signed frames against the emulated board, as an attacker on the radio link meets them: a raw
socket client sends unsigned, forged, replayed (in the session, and after a reboot) and
wrong-key frames; the board stays disarmed and counts each (``unauthenticated_frames``). Also
``omniadrc keygen`` (file mode, no overwrite) and the one-line errors of a wrong or missing
key. What is checked is what the board says from outside (its answers, its ``status``)."""

from __future__ import annotations

import os
import secrets
import stat
import struct
import time
import zlib

import pytest

from conftest import EMULATOR_MISSING, run_cli
from omniadrc import _native as n
from omniadrc.link.emulator import Emulator
from omniadrc.link.serial_link import SerialLink

F = n.STATE_FLAGS
needs_emulator = pytest.mark.skipif(EMULATOR_MISSING is not None, reason=EMULATOR_MISSING or "")

POSE = {"type": "pose", "x": 0.5, "y": 0.0, "psi": 0.0, "valid": True}
CONFIG = {
    "delay_samples": 40, "extended_states": 3, "discretization": "exact",
    "controller": "proposed", "predictor_stages": 0, "sample_time": 0.005,
    "damping": 1.5, "natural_frequency": 5.0, "extra_pole": 130.0,
    "tracking_gain": [1.5, 1.5, 1.5], "max_vx": 0.4, "max_vy": 0.4, "max_w": 3.5,
    "max_wheel_speed": 0.0, "wheel_radius": 0.05, "base_radius": 0.15,
    "wheel_angle": 0.5235988, "speed_kp": 0.0, "speed_ki": 0.0, "speed_ff": 0.05,
    "telemetry_divider": 1,
    "delay_estimation": None,
    "stage_gain": [3.0, 3.0, 3.0], "error_prediction": "exponential", "blend_start": None,
    "command_filter": 0.0,
    "predictor": {"terms": [6, 6, 6], "filter_bandwidth": [0.0, 0.0, 0.0],
                  "outer_bandwidth": [0.0, 0.0, 0.0], "oscillator": 0.0},
}


def _cobs_decode(frame: bytes) -> bytes:
    out, i, data = bytearray(), 0, frame.rstrip(b"\x00")
    while i < len(data):
        code = data[i]
        out += data[i + 1:i + code]
        i += code
        if code < 0xFF and i < len(data):
            out.append(0)
    return bytes(out)


def _cobs_encode(payload: bytes) -> bytes:
    out, block = bytearray(), bytearray()
    for b in payload:
        if b == 0:
            out += bytes([len(block) + 1]) + block
            block = bytearray()
        else:
            block.append(b)
    return bytes(out + bytes([len(block) + 1]) + block + b"\x00")


def forge(frame: bytes, at: int) -> bytes:
    """``frame`` with payload byte ``at`` changed and the CRC fixed up (CRC-32/ISO-HDLC is
    zlib's): what an attacker who knows the protocol, not the key, can make."""
    p = bytearray(_cobs_decode(frame))
    p[at] ^= 0x01
    p[-4:] = struct.pack("<I", zlib.crc32(bytes(p[:-4])))
    return _cobs_encode(bytes(p))


class Client:
    """A raw client on the emulator's link: sends the bytes it is given, collects answers."""

    def __init__(self, link: SerialLink) -> None:
        self.link = link
        self.got: list[dict] = []

    def answer(self, want, timeout: float = 2.0) -> dict | None:
        deadline = time.monotonic() + timeout
        while True:
            for m in self.got:
                if want(m):
                    self.got.remove(m)
                    return m
            if time.monotonic() >= deadline:
                return None
            self.got.extend(r.message for r in self.link.poll(0.05))

    def hello(self, nonce: int) -> dict:
        for _ in range(20):  # QEMU drops what arrives before the firmware's UART is up
            self.link.send({"type": "hello", "host_nonce": nonce, "virtual_time": False})
            reply = self.answer(lambda m: m["type"] == "session", 0.25)
            if reply is not None:
                return reply
        raise AssertionError("no session reply")

    def status(self) -> dict:
        self.link.send({"type": "status_request", "seq": 9})
        st = self.answer(lambda m: m["type"] == "status" and m["seq"] == 9)
        assert st is not None, "no status"
        return st

    def unauthenticated(self) -> int:
        return int(self.status()["counters"]["unauthenticated_frames"])

    def pose(self, seq: int) -> None:
        self.link.send({**POSE, "seq": seq, "host_time_us": round(time.monotonic() * 1e6)})

    def ack(self, cmd_seq: int, timeout: float = 1.0) -> dict | None:
        return self.answer(lambda m: m["type"] == "ack" and m["cmd_seq"] == cmd_seq, timeout)


def test_keygen_writes_a_0600_key_and_never_overwrites(tmp_path):
    out = tmp_path / "robot.key"
    r = run_cli(["keygen", "--out", str(out)])
    assert r.returncode == 0, r.stderr
    assert stat.S_IMODE(out.stat().st_mode) == 0o600 and out.stat().st_size == 32
    key = out.read_bytes()
    assert n.link_key_kind(key) == "key"
    again = run_cli(["keygen", "--out", str(out)])
    assert again.returncode != 0 and again.stdout == ""
    (line,) = again.stderr.strip().splitlines()
    assert "already exists" in line and "Traceback" not in again.stderr
    assert out.read_bytes() == key
    other = tmp_path / "other.key"
    assert run_cli(["keygen", "--out", str(other)]).returncode == 0
    assert other.read_bytes() != key


@needs_emulator
def test_unsigned_forged_replayed_and_wrong_key_frames_leave_the_board_disarmed_counted():
    key = secrets.token_bytes(32)
    with Emulator(key=key) as emu:
        link = SerialLink(emu.url, key=emu.key).open()
        c = Client(link)
        try:
            reply = c.hello(0x51)
            assert reply["accepted"] and link.auth.accept_reply(reply)
            assert reply["state_flags"] & F["keyed"]
            link.send({"type": "set_config", "cmd_seq": 1, "config": CONFIG})
            assert c.ack(1)["accepted"]
            c.pose(1)
            recorded_hello = link.sign({"type": "hello", "host_nonce": 0x51,
                                        "virtual_time": False})
            base = c.unauthenticated()

            def refused(frame: bytes, seq: int, what: str) -> None:
                nonlocal base
                c.pose(seq)  # a fresh pose: only the authentication can refuse the arm
                link.write(frame)
                assert c.ack(cmd_seq=frame_cmd_seq(frame), timeout=0.5) is None, what
                st = c.status()
                assert not st["state_flags"] & F["armed"], what
                assert st["counters"]["unauthenticated_frames"] == base + 1, what
                base += 1

            refused(n.encode_host({"type": "arm", "cmd_seq": 40}), 2, "unsigned")
            refused(forge(link.sign({"type": "arm", "cmd_seq": 41}), 4), 3, "forged")
            stranger = n.LinkAuth(secrets.token_bytes(32))
            refused(stranger.encode({"type": "arm", "cmd_seq": 42}), 4, "wrong key")
            # Replayed: the genuine arm is taken once (then disarmed), never again.
            c.pose(5)
            arm = link.sign({"type": "arm", "cmd_seq": 2})
            link.write(arm)
            assert c.ack(2)["accepted"]
            link.send({"type": "disarm", "cmd_seq": 3})
            assert c.ack(3)["accepted"]
            refused(arm, 6, "replayed")
        finally:
            link.close()
        recorded = [recorded_hello, arm]

    # After a reboot (the same key, a new boot nonce) the whole recorded exchange is refused:
    # the recorded hello opens a session (while disarmed), whose key the recording lacks.
    with Emulator(key=key) as emu:
        link = SerialLink(emu.url, key=emu.key).open()
        c = Client(link)
        try:
            c.hello(0x99)  # the board is up (and a session another host holds)
            link.write(recorded[0])
            assert c.answer(lambda m: m["type"] == "session" and m["host_nonce"] == 0x51)
            link.send({"type": "pose", "seq": 1, "host_time_us": 1, "x": 0.5, "y": 0.0,
                       "psi": 0.0, "valid": True})
            link.write(recorded[1])
            assert c.ack(2, timeout=0.5) is None
            st = c.status()
            assert not st["state_flags"] & F["armed"]
            assert st["counters"]["unauthenticated_frames"] >= 2  # our pose and the arm
        finally:
            link.close()


def frame_cmd_seq(frame: bytes) -> int:
    """The ``cmd_seq`` of an encoded command frame (read without checking its tag)."""
    return int(n.decode_host(frame)["cmd_seq"])


@needs_emulator
def test_a_wrong_or_missing_key_is_one_line_and_a_keyless_board_refuses_to_arm(tmp_path):
    wrong = tmp_path / "wrong.key"
    assert run_cli(["keygen", "--out", str(wrong)]).returncode == 0
    with Emulator() as emu:
        for args, words in (
            (["stream", "--port", emu.url, "--key", str(wrong), "--source", "sim",
              "--duration", "0.5", "--no-status"], "refused our key"),
            (["status", "--port", emu.url, "--key", str(wrong)], "refused our key"),
            (["status", "--port", emu.url], "pass --key FILE"),
            (["status", "--port", emu.url, "--key", str(tmp_path / "none.key")],
             "no such key file"),
        ):
            r = run_cli(args)
            assert r.returncode != 0, args
            (line,) = r.stderr.strip().splitlines()
            assert words in line and "Traceback" not in r.stderr, (args, r.stderr)
    with Emulator(key=None) as emu:
        st = run_cli(["status", "--port", emu.url, "--json"])
        assert st.returncode == 0, st.stderr
        assert '"keyed": false' in st.stdout and '"insecure": false' in st.stdout
        r = run_cli(["stream", "--port", emu.url, "--source", "sim", "--duration", "0.5",
                     "--no-status"])
        assert r.returncode != 0
        (line,) = r.stderr.strip().splitlines()
        assert "no link key" in line, r.stderr
    assert os.path.exists(wrong)
