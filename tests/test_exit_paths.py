"""Every way a host session ends leaves the board stopped and disarmed by the host: Ctrl-C,
SIGTERM and SIGHUP during the run, a second Ctrl-C during the orderly stop, an exception in
the pose source, and Ctrl-C while arming. Each is checked against the emulated board from
outside, after the session is over: a fresh connection and the board's ``status`` report (not
armed, not running, and no safety event: a board disarmed by its own link-loss rule would
mean the host's disarm never came). Also: an unreachable or silent motion-capture
server ends within seconds with a clear error, and the session log reaches the disk at least
every second and is synced on close.

The tests against the emulator are skipped, with the reason, only when QEMU or the emulator
image is missing."""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import run_cli
from omniadrc import _native as n
from omniadrc.link.emulator import Emulator, EmulatorError, default_image
from omniadrc.link.errors import LinkError
from omniadrc.link.logfile import LogWriter, iter_records
from omniadrc.link.serial_link import SerialLink
from omniadrc.link.session import Session, StreamOptions
from omniadrc.link.sources import MocapSource, RealtimeSource, Sample, SimSource
from omniadrc.link.status import ask
from omniadrc.scenario import apply_overrides, load_scenario, validate_scenario


def _reason() -> str | None:
    if shutil.which("qemu-system-arm") is None:
        return "qemu-system-arm is not installed"
    try:
        default_image()
    except EmulatorError as exc:
        return str(exc)
    return None


REASON = _reason()
needs_emulator = pytest.mark.skipif(REASON is not None, reason=REASON or "")
FLAGS = n.STATE_FLAGS


def assert_disarmed_by_the_host(url: str, key: bytes | None) -> None:
    """The board's own ``status`` report, asked on a fresh connection (no session): not armed,
    not running, and no safety event (the board did not disarm itself: the host's disarm came)."""
    status = ask(url, key=key)
    names = n.state_flag_names(status["state_flags"])
    assert not status["state_flags"] & FLAGS["armed"], names
    assert not status["state_flags"] & FLAGS["running"], names
    assert not status["state_flags"] & FLAGS["link_lost_disarmed"], names
    assert status["last_safety_event"] is None, status["last_safety_event"]


def scenario(duration: float):
    return validate_scenario(
        apply_overrides(load_scenario("paper-experiment"), tau=0.1, duration=duration)
    )


def wait_for_event(log: Path, name: str, proc: subprocess.Popen[str], timeout: float) -> None:
    """Waits until the session log (flushed every 0.5 s) records event ``name``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()[1]
        if log.exists():
            for line in log.read_text().splitlines():
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError:
                    continue  # a line being written
                if rec.get("kind") == "event" and rec.get("event") == name:
                    return
        time.sleep(0.1)
    raise AssertionError(f"no {name!r} event in {log} within {timeout} s")


@needs_emulator
@pytest.mark.parametrize(
    "signals,status",
    [((signal.SIGINT,), 130), ((signal.SIGTERM,), 128 + signal.SIGTERM),
     ((signal.SIGHUP,), 128 + signal.SIGHUP)],
    ids=["Ctrl-C", "SIGTERM", "SIGHUP"],
)
def test_a_signal_during_the_run_stops_and_disarms_the_board(tmp_path, signals, status):
    log = tmp_path / "session.jsonl"
    with Emulator() as emu:
        proc = subprocess.Popen(
            [sys.executable, "-m", "omniadrc", "stream", "--port", emu.url, "--key", emu.key_path,
             "--source", "sim", "--duration", "60", "--log", str(log), "--no-status", "--json"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        try:
            wait_for_event(log, "started", proc, timeout=60)
            time.sleep(0.3)
            for s in signals:
                proc.send_signal(s)
            out, err = proc.communicate(timeout=20)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
        assert proc.returncode == status, err
        assert json.loads(out)["interrupted"] is True
        events = [r["event"] for r in iter_records(log) if r["kind"] == "event"]
        assert events.index("stopped") < events.index("disarmed"), events
        assert_disarmed_by_the_host(emu.url, emu.key)


class SecondCtrlC(Session):
    """A real SIGINT at step 100 of the run, and a second one as the orderly stop begins."""

    second_at: float | None = None

    def _record(self, k, *args, **kwargs):
        super()._record(k, *args, **kwargs)
        if k == 100:
            signal.raise_signal(signal.SIGINT)

    def _stop_if_running(self):
        if self.second_at is None:
            self.second_at = time.monotonic()
            signal.raise_signal(signal.SIGINT)
        super()._stop_if_running()


@needs_emulator
def test_a_second_ctrl_c_leaves_at_once_with_stop_and_disarm_sent():
    sc = scenario(30.0)
    with Emulator() as emu:
        link = SerialLink(emu.url, key=emu.key).open()
        session = SecondCtrlC(link, SimSource(sc), sc, StreamOptions(status=False))
        try:
            with pytest.raises(KeyboardInterrupt):
                session.run()
            left = time.monotonic()
        finally:
            link.close()
        assert session.second_at is not None and left - session.second_at < 0.2
        events = [e["event"] for e in session.events]
        assert "interrupted" in events and "shutdown_interrupted" in events
        assert "disarmed" not in events  # no acknowledgement was waited for
        assert_disarmed_by_the_host(emu.url, emu.key)


class BrokenSource(RealtimeSource):
    """A pose source that raises after ``fail_after`` samples of the run. It is paced by the
    board (lockstep, like a log replayed with ``lockstep=True``): the board's safety clock is
    then the host's virtual time, so a stalled host on a loaded machine cannot make the board
    disarm itself before the host's own disarm, which is what the test checks."""

    name = "broken"
    lockstep = True

    def __init__(self, fail_after: int) -> None:
        # a sample's time is the run's own (from 0 at the first sample of the run, 200 Hz)
        super().__init__(clock=lambda: 0.005 * max(0, self.samples - 1))
        self.fail_after = fail_after

    def _pose(self) -> Sample:
        return Sample(self.clock(), 0.55, 0.061, math.pi / 2, True)

    def preroll_sample(self) -> Sample:
        return self._pose()

    def next_sample(self) -> Sample:
        self.samples += 1
        if self.samples > self.fail_after:
            raise RuntimeError("the pose source broke")
        return self._pose()


@needs_emulator
def test_an_exception_in_the_pose_source_stops_and_disarms_the_board():
    sc = scenario(30.0)
    with Emulator() as emu:
        link = SerialLink(emu.url, key=emu.key).open()
        session = Session(link, BrokenSource(100), sc, StreamOptions(status=False))
        try:
            with pytest.raises(RuntimeError, match="the pose source broke"):
                session.run()
        finally:
            link.close()
        events = [e["event"] for e in session.events]
        assert events.index("started") < events.index("stopped") < events.index("disarmed")
        assert_disarmed_by_the_host(emu.url, emu.key)


class CtrlCWhileArming(Session):
    """A real SIGINT right after the ``arm`` frame went out, before its acknowledgement."""

    arm_seq: int | None = None

    def _send_frame(self, frame, kind, tags=None):
        out = super()._send_frame(frame, kind, tags)
        if kind == "arm" and self.arm_seq is None:
            self.arm_seq = self.cmd_seq
            signal.raise_signal(signal.SIGINT)
        return out


@needs_emulator
def test_ctrl_c_while_arming_disarms_the_board():
    sc = scenario(30.0)
    with Emulator() as emu:
        link = SerialLink(emu.url, key=emu.key).open()
        session = CtrlCWhileArming(link, SimSource(sc), sc, StreamOptions(status=False))
        try:
            result = session.run()
        finally:
            link.close()
        assert result.interrupted and session.arm_seq is not None
        # the board did arm (its ack came during the shutdown), and was disarmed after
        assert session.acks[session.arm_seq]["accepted"]
        assert "disarmed" in [e["event"] for e in session.events]
        assert_disarmed_by_the_host(emu.url, emu.key)


def _closed_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = int(s.getsockname()[1])
    s.close()
    return port


def test_an_unreachable_motion_capture_server_ends_within_seconds_with_a_clear_error():
    """``motioncapture.connect("vicon", …)`` to a closed loopback port blocks forever (with the
    interpreter lock held); the source gives up after 5 s with one line."""
    pytest.importorskip("motioncapture", reason="pip install 'omniadrc[mocap]'")
    port = _closed_port()
    t0 = time.monotonic()
    r = run_cli(["stream", "--port", f"socket://127.0.0.1:{_closed_port()}", "--source", "mocap",
                 "--system", "vicon", "--host", f"127.0.0.1:{port}", "--no-status"])
    assert time.monotonic() - t0 < 8
    assert r.returncode == 1 and r.stdout == ""
    (line,) = r.stderr.strip().splitlines()
    assert f"motion capture vicon at 127.0.0.1:{port}: no connection within 5 s" in line


def test_a_motion_capture_server_that_stops_sending_ends_with_a_clear_error():
    pytest.importorskip("motioncapture", reason="pip install 'omniadrc[mocap]'")
    with socket.socket() as silent:
        silent.bind(("127.0.0.1", 0))
        silent.listen(1)
        host = f"127.0.0.1:{silent.getsockname()[1]}"
        source = MocapSource("vicon", "robot", host=host, connect_timeout=3, frame_timeout=1)
        try:
            t0 = time.monotonic()
            with pytest.raises(LinkError, match=r"vicon at .*: no frame for 1 s"):
                source.next_sample()
            assert time.monotonic() - t0 < 3
        finally:
            source.close()


def test_the_session_log_reaches_the_disk_every_half_second_and_is_synced_on_close(
    tmp_path, monkeypatch
):
    synced = []
    real_fsync = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (synced.append(fd), real_fsync(fd))[1])
    path = tmp_path / "log.jsonl"
    log = LogWriter(path)
    log.write("event", 0.0, event="first")
    deadline = time.monotonic() + 2.0
    while "first" not in path.read_text() and time.monotonic() < deadline:
        time.sleep(0.05)
    # no further record came, and the first is in the file within the flush interval
    assert time.monotonic() < deadline - 1.0
    assert not synced
    log.write("event", 0.1, event="last")
    log.close()
    assert len(synced) == 1
    assert [r["event"] for r in iter_records(path)] == ["first", "last"]
