"""Sessions against the emulated board, as a lab user meets them: two ``stream`` runs in a row
on one running board, ``status`` between them, a host killed with SIGKILL in the middle of a
live run, and a stranger's frames on the link. What is checked is what the board says from
outside (its ``status`` report, its answers), never the host's bookkeeping."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import EMULATOR_MISSING, run_cli
from omniadrc import _native as n
from omniadrc.link.emulator import Emulator, default_image
from omniadrc.link.serial_link import SerialLink
from omniadrc.link.status import ask

REASON = EMULATOR_MISSING
pytestmark = pytest.mark.skipif(REASON is not None, reason=REASON or "")
F = n.STATE_FLAGS


def _stream(emu: Emulator, *extra: str) -> dict:
    r = run_cli(["stream", "--port", emu.url, "--key", emu.key_path, "--source", "sim",
                 "--duration", "1.5", "--json", "--no-status", *extra])
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def test_two_sessions_in_a_row_status_between_and_a_stranger_refused():
    with Emulator() as emu:
        first = _stream(emu)
        st = run_cli(["status", "--port", emu.url, "--key", emu.key_path, "--json"])
        assert st.returncode == 0, st.stderr
        status = json.loads(st.stdout)
        assert status["session"] == {"host_nonce": first["link"]["session"]["host_nonce"]}
        assert status["sessions"] == 1 and not status["armed"] and not status["running"]
        assert status["boot_nonce"] == first["link"]["session"]["boot_nonce"]
        assert status["counters"]["tx_dropped"] == 0
        # the second run on the same board (its first session's gate would refuse every pose)
        second = _stream(emu)
        assert second["horizon_s"] == pytest.approx(1.5)
        assert second["link"]["missing_replies"] == 0
        after = ask(emu.url, key=emu.key)
        assert after["sessions"] == 2
        assert after["session_nonce"] == second["link"]["session"]["host_nonce"]
        assert after["session_nonce"] != first["link"]["session"]["host_nonce"]

        # A stranger, while a host holds the board armed, cannot open a session.
        link = SerialLink(emu.url, key=emu.key).open()
        try:
            def answer(kind: str, timeout: float = 2.0) -> dict | None:
                deadline = time.monotonic() + timeout
                while time.monotonic() < deadline:
                    for r in link.poll(0.05):
                        if r.message["type"] == kind:
                            return r.message
                return None

            link.write(link.sign({"type": "hello", "host_nonce": 11, "virtual_time": True}))
            reply = answer("session")
            assert reply["accepted"] and link.auth.accept_reply(reply)
            for cmd_seq, msg in enumerate(
                [{"type": "set_config", "config": _config()}, {"type": "arm"}], start=1
            ):
                if msg["type"] == "arm":
                    link.write(link.sign({"type": "pose", "seq": 1, "host_time_us": 5,
                                              "x": 0.5, "y": 0.0, "psi": 0.0, "valid": True}))
                    assert answer("telemetry") is not None
                link.write(link.sign({**msg, "cmd_seq": cmd_seq}))
                ack = answer("ack")
                assert ack and ack["accepted"], ack
            link.write(link.sign({"type": "hello", "host_nonce": 12, "virtual_time": True}))
            refused = answer("session")
            assert refused and not refused["accepted"] and refused["reason"] == "session_busy"
            link.write(link.sign({"type": "disarm", "cmd_seq": 3}))
            assert answer("ack")["accepted"]
        finally:
            link.close()


def _config() -> dict:
    return {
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


def test_a_host_killed_mid_run_leaves_the_board_disarmed_and_the_next_session_runs(tmp_path):
    pytest.importorskip("motioncapture", reason="pip install 'omniadrc[mocap]'")
    log = tmp_path / "live.jsonl"
    with Emulator() as emu:
        proc = subprocess.Popen(
            [sys.executable, "-m", "omniadrc", "stream", "--port", emu.url, "--key", emu.key_path,
             "--source", "mocap", "--system", "mock", "--subject", "robot", "--duration", "60",
             "--log", str(log), "--no-status"],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        )
        try:
            deadline = time.monotonic() + 60
            started = False
            while time.monotonic() < deadline and not started:
                time.sleep(0.2)
                assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
                text = log.read_text() if log.exists() else ""
                started = '"event": "started"' in text or '"event":"started"' in text
            assert started, "the live session did not start"
            time.sleep(1.0)  # running, armed
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        time.sleep(0.5)
        status = ask(emu.url, key=emu.key)
        assert not status["state_flags"] & (F["armed"] | F["running"])
        assert status["state_flags"] & F["link_lost_disarmed"]
        event = status["last_safety_event"]
        # a live (real-time) session: the emulated board's clock runs on by itself, so the
        # 150 ms rule acts as on the Discovery (2 ms early, checked every millisecond)
        assert event["kind"] == "disarm"
        assert 147_000 <= event["since_valid_us"] <= 150_000, event
        nxt = _stream(emu)
        assert nxt["horizon_s"] == pytest.approx(1.5)
        assert ask(emu.url, key=emu.key)["sessions"] == 2


def test_status_of_a_port_without_a_board_is_one_clear_line(tmp_path):
    with Emulator(image=Path(default_image())) as emu:
        url = emu.url
    # the emulator is gone: nothing listens on that port any more
    r = run_cli(["status", "--port", url, "--timeout", "1"])
    assert r.returncode == 1 and r.stdout == ""
    (line,) = r.stderr.strip().splitlines()
    assert line.startswith("omniadrc status: error:") and url.split("//")[-1] in line


def _live_run(baud: int, poses: int = 600) -> tuple[list[dict], dict]:
    """A live (real-time) session by hand over the emulated UART at ``baud``: poses stamped
    with the host's clock, 50 Hz while setting up and 200 Hz during the trajectory. Returns
    the board's telemetry during the run and its status after."""
    from omniadrc.link.linkmodel import LinkModel

    config = {**_config(), "telemetry_divider": 8}  # what a slow UART can carry back
    with Emulator(link_model=LinkModel("uart", baud=baud)) as emu:
        link = SerialLink(emu.url, baudrate=baud, key=emu.key).open()
        got: list[dict] = []
        seq = 0

        def pose_and_pump(until: float) -> None:
            nonlocal seq
            seq += 1
            link.write(link.sign({
                "type": "pose", "seq": seq, "host_time_us": round(time.monotonic() * 1e6),
                "x": 0.5, "y": 0.0, "psi": 0.0, "valid": True}))
            while True:
                got.extend(r.message for r in link.poll(max(0.0, until - time.monotonic())))
                if time.monotonic() >= until:
                    return

        def answer(kind: str) -> dict:
            deadline = time.monotonic() + 3.0
            while time.monotonic() < deadline:
                for m in got:
                    if m["type"] == kind:
                        got.remove(m)
                        return m
                # 50 Hz while setting up: within the UART's rate (no backlog before the run)
                pose_and_pump(time.monotonic() + 0.02)
            raise AssertionError(f"no {kind}")

        try:
            for _ in range(20):  # QEMU drops what arrives before the firmware's UART is up
                link.write(link.sign({"type": "hello", "host_nonce": 77,
                                          "virtual_time": False}))
                pose_and_pump(time.monotonic() + 0.1)
                if any(m["type"] == "session" for m in got):
                    break
            reply = answer("session")
            assert reply["accepted"] and link.auth.accept_reply(reply)
            for cmd_seq, msg in enumerate([
                {"type": "set_config", "config": config}, {"type": "arm"},
                {"type": "start_trajectory", "start_time_us": 0,
                 "trajectory": {"kind": "paper_experiment"}, "initial_estimate": None},
            ], start=1):
                link.write(link.sign({**msg, "cmd_seq": cmd_seq}))
                ack = answer("ack")
                assert ack["accepted"], (msg["type"], ack)
            got.clear()
            t0 = time.monotonic()
            for k in range(poses):
                pose_and_pump(t0 + (k + 1) * 0.005)
        finally:
            link.close()
        status = ask(emu.url, baud=baud, key=emu.key)
    return [m for m in got if m["type"] == "telemetry"], status


def test_a_backed_up_link_is_a_lost_link():
    """200 Hz of 46-byte signed poses need 9,200 bytes/s: a 57600-baud UART carries 5,760
    (37 % less), so the poses queue up in order, ever later. (At 80000 baud, 13 % less, a host
    slowed by a loaded machine may not send fast enough to build a backlog at all.) The board
    bounds how much the latency may grow (50 ms beyond the session's own) and then acts as on
    a lost link: zero command, disarm, both reported, the late poses counted as stale."""
    tel, status = _live_run(57600)
    reports = [m for m in tel if m["state_flags"] & F["safety_report"]]
    # One zero-command report and then the disarm report. On a loaded machine the host itself
    # may stall while the backlog grows, a pose within bounds may then come through between
    # the two, and the board zeroes the command again: more than one zero-command report
    # (each 47-50 ms after the last pose it used), but always a single disarm, last.
    armed = [bool(r["state_flags"] & F["armed"]) for r in reports]
    assert len(armed) >= 2 and armed == [True] * (len(armed) - 1) + [False], reports
    assert all(47_000 <= r["step_cost"] <= 50_000 for r in reports[:-1]), reports
    assert 147_000 <= reports[-1]["step_cost"] <= 150_000
    assert status["counters"]["stale_poses"] > 10
    assert not status["state_flags"] & F["armed"]

    running = [m for m in tel if m["state_flags"] & F["running"]
               and not m["state_flags"] & F["safety_report"]]
    assert running, "the trajectory ran before the backlog grew"
