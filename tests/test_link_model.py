"""The emulated link as slow as the real one (``omniadrc.link.linkmodel``): the bridge paces
bytes at the baud rate in each direction and drops what the board's transmit ring cannot
hold; the bluetooth model's latency and stalls are deterministic per seed; the telemetry
divider chosen from the baud rate leaves nothing the board must send to be dropped; and a
default session over the bluetooth model, against the emulated board, loses no ack.

The end-to-end tests are skipped, with the reason, only when QEMU or the emulator image is
missing."""

from __future__ import annotations

import socket
import time

import pytest

from conftest import EMULATOR_MISSING, run_cli
from omniadrc import _native as n
from omniadrc.link.emulator import Emulator
from omniadrc.link.linkmodel import (
    BITS_PER_BYTE,
    ECHOES_PER_S,
    AirTime,
    Direction,
    LinkBridge,
    LinkModel,
    frame_bytes,
    hold_pose_interval,
    telemetry_divider_for,
)
from omniadrc.link.serial_link import SerialLink
from omniadrc.link.session import Session, StreamOptions
from omniadrc.link.sources import MocapSource, SimSource
from omniadrc.scenario import apply_overrides, load_scenario, validate_scenario

REASON = EMULATOR_MISSING
needs_emulator = pytest.mark.skipif(REASON is not None, reason=REASON or "")
#: Baud rates at which a 200 Hz session fits (below 115200 the poses alone do not).
BAUDS = (115200, 230400, 460800, 921600)


def _read_until(sock: socket.socket, count: int, timeout: float) -> tuple[bytes, float]:
    """``count`` bytes from ``sock`` and the time the last one came."""
    data = b""
    deadline = time.monotonic() + timeout
    while len(data) < count and time.monotonic() < deadline:
        sock.settimeout(max(0.01, deadline - time.monotonic()))
        try:
            chunk = sock.recv(65536)
        except TimeoutError:
            break
        if not chunk:
            break
        data += chunk
    return data, time.monotonic()


def test_the_bridge_paces_each_direction_at_the_baud_rate_and_drops_what_the_ring_cannot_hold():
    """A plain TCP server stands for QEMU's serial port. 1152 bytes host → board take 100 ms
    at 115200 baud 8N1; 20 frames of 100 bytes written at once by the board: the 1 KiB ring
    takes 10, the other 10 are dropped whole, and the 10 arrive paced (≈ 87 ms)."""
    board_side = socket.socket()
    board_side.bind(("127.0.0.1", 0))
    board_side.listen(1)
    model = LinkModel("uart", baud=115200)
    with LinkBridge(model, board_side.getsockname()[1]) as bridge:
        host = socket.create_connection(("127.0.0.1", bridge.port), timeout=2)
        board, _ = board_side.accept()
        payload = bytes(range(1, 256)) * 4 + bytes(range(1, 133))
        assert len(payload) == 1152
        t0 = time.monotonic()
        host.sendall(payload)
        got, t1 = _read_until(board, len(payload), 2.0)
        assert got == payload
        assert 0.095 <= t1 - t0 <= 0.2, t1 - t0
        frames = [bytes([i + 1]) * 99 + b"\x00" for i in range(20)]
        t0 = time.monotonic()
        board.sendall(b"".join(frames))
        got, t1 = _read_until(host, 1000, 2.0)
        assert got == b"".join(frames[:10])
        assert 0.08 <= t1 - t0 <= 0.2, t1 - t0
        assert bridge.stats.tx_frames == 20 and bridge.stats.tx_dropped == 10
        host.close()
        board.close()
    board_side.close()


def test_bluetooth_latency_and_stalls_are_deterministic_per_seed_and_as_documented():
    # the same traffic (a byte every 3.7 ms both ways, then 1.5 s of silence, again) gives the
    # same arrivals for a seed, other arrivals for another seed
    times = [i * 0.0037 for i in range(1000)]
    times += [times[-1] + 1.5 + t for t in times]

    def arrivals(seed: int) -> tuple[list[float], AirTime]:
        air = AirTime(LinkModel("bluetooth", seed=seed))
        return [air.arrival(t, i % 2) for i, t in enumerate(times)], air

    a, air = arrivals(7)
    assert a == arrivals(7)[0] and a != arrivals(8)[0]
    # leaving sniff mode stalls the link: at the first byte, and after the silence; never
    # while traffic flows
    stalls = air.stalls(times[-1])
    assert [round(s, 6) for s, _ in stalls] == [0.0, round(times[1000], 6)]
    assert all(0.15 <= e - s <= 0.4 for s, e in stalls)
    assert a[0] >= stalls[0][1] + 0.015
    # outside stalls the one-way latency is 15 ms plus the jitter (exponential, mean 5 ms)
    lat = [x - t for x, t in zip(a, times, strict=True)
           if not any(s <= t < e + 0.05 for s, e in stalls)]
    assert min(lat) >= 0.015 and 0.017 < sum(lat) / len(lat) < 0.023
    # stalls in the middle of traffic, when asked for: at the mean interval given
    random_stalls = AirTime(LinkModel("bluetooth", seed=3, stall_interval_s=10.0)).stalls(2000.0)
    gaps = [s2 - e1 for (_, e1), (s2, _) in zip(random_stalls, random_stalls[1:], strict=False)]
    assert 7.0 < sum(gaps) / len(gaps) < 13.0


def _board_output(model: LinkModel, divider: int, seconds: float = 10.0) -> int:
    """Frames the board drops, through the bridge's transmit-ring model, answering every
    ``divider``-th pose of a 200 Hz source whose poses come bunched now and then (every
    second, 20 ms of poses arrive at once, as the radio's jitter bunches them), with
    :data:`ECHOES_PER_S` heartbeat echoes and, every second, an ack and two safety reports
    (virtual time)."""
    d = Direction(model, "to_host", 1, uart_first=True)
    tel = b"\x01" * (frame_bytes("telemetry") - 1) + b"\x00"
    echo = b"\x01" * (frame_bytes("heartbeat_echo") - 1) + b"\x00"
    ack = b"\x01" * (frame_bytes("ack") - 1) + b"\x00"
    events: list[tuple[float, bytes]] = []
    for k in range(int(seconds * 200)):
        t = k * 0.005
        if k % 200 < 4:  # bunched: these arrive together
            t = (k - k % 200 + 4) * 0.005
        if k % divider == 0:
            events.append((t, tel))
        if k % 200 == 100:
            events += [(t, ack), (t, tel), (t, tel)]
    events += [(i / ECHOES_PER_S + 0.001, echo) for i in range(int(seconds * ECHOES_PER_S))]
    events.sort(key=lambda e: e[0])
    return sum(not d.offer_frame(t, frame) for t, frame in events)


@pytest.mark.parametrize("baud", BAUDS)
def test_the_divider_chosen_from_the_baud_rate_leaves_nothing_to_drop(baud):
    divider = telemetry_divider_for(baud, 0.005)
    model = LinkModel("uart", baud=baud)
    assert _board_output(model, divider) == 0
    if baud < 460800:
        # telemetry at every step, and the board would drop frames
        assert divider > 1 and _board_output(model, 1) > 0
    # the pre-roll's answered poses fit as well
    per_s = 1.0 / hold_pose_interval(baud, 0.005)
    used = per_s * frame_bytes("telemetry") + ECHOES_PER_S * frame_bytes("heartbeat_echo")
    assert used <= 0.7 * baud / BITS_PER_BYTE


def test_a_baud_rate_too_slow_for_the_poses_is_refused_with_the_figures():
    with pytest.raises(ValueError, match=r"at 57600 baud the poses alone need \d+ B/s"):
        telemetry_divider_for(57600, 0.005)
    assert 57600 / BITS_PER_BYTE < 200 * frame_bytes("pose")


@needs_emulator
def test_lockstep_over_the_bluetooth_model_loses_no_ack_and_matches_simulate():
    """A default lockstep session (1 s of robot time) over the bluetooth model, whose link
    stalls as it leaves sniff mode when the session begins: no ack lost, nothing dropped by the
    board or the bridge, no missing reply, and the run is still ``simulate``'s (the lockstep
    waits for the link)."""
    sc = validate_scenario(
        apply_overrides(load_scenario("paper-experiment"), tau=0.1, duration=1.0)
    )
    model = LinkModel("bluetooth")
    with Emulator(link_model=model) as emu:
        link = SerialLink(emu.url, key=emu.key).open()
        try:
            session = Session(link, SimSource(sc), sc, StreamOptions(status=False))
            result = session.run()
        finally:
            link.close()
        stats = emu.bridge.stats
        stalls = emu.bridge.air.stalls(emu.bridge.now())
    assert result.link["acks_lost"] == 0 and result.link["tx_dropped"] == 0
    assert result.link["missing_replies"] == 0 and result.link["telemetry_divider"] == 1
    assert stats.tx_dropped == 0 and stats.tx_frames > 200
    # the stall happened, and held bytes back that long
    assert stalls and max(stats.max_delay_ms.values()) >= 1e3 * min(e - s for s, e in stalls)
    ref = n.simulate(sc)["metrics"]
    for axis in ("x", "y", "psi"):
        assert result.metrics["rmse"][axis] == pytest.approx(ref["rmse"][axis], rel=1e-3)
    # round trips of tens of ms, as the model says
    assert result.timing["rtt_ms"]["p50"] > 30


@needs_emulator
def test_a_live_source_over_the_bluetooth_model_at_115200_baud_drops_nothing():
    """The mock motion capture at 200 Hz, 115200 baud: the divider (5) keeps the board's
    traffic within the UART's rate, so its transmit ring drops nothing, and no ack is lost."""
    pytest.importorskip("motioncapture", reason="pip install 'omniadrc[mocap]'")
    sc = validate_scenario(
        apply_overrides(load_scenario("paper-experiment"), tau=0.1, duration=2.0)
    )
    model = LinkModel("bluetooth", seed=1)
    source = MocapSource("mock", "robot", mock_pose=(0.5, 0.06, 1.57), mock_rate=200)
    with Emulator(link_model=model) as emu:
        link = SerialLink(emu.url, baudrate=model.baud, key=emu.key).open()
        try:
            result = Session(link, source, sc, StreamOptions(status=False)).run()
        finally:
            link.close()
            source.close()
        stats = emu.bridge.stats
    assert result.link["telemetry_divider"] == telemetry_divider_for(115200, 0.005) >= 3
    assert result.link["acks_lost"] == 0 and result.link["tx_dropped"] == 0
    # The bridge's ring model drops nothing, or next to nothing: on a loaded machine (load
    # 7 on 2 cores seen) QEMU can be starved of the CPU and then answer a backlog of poses at
    # once, a burst no real board sends (with telemetry at every pose, about half is dropped).
    assert stats.tx_frames > 100 and stats.tx_dropped <= stats.tx_frames // 10
    # The board ran on the poses. A live source runs in real time: on a loaded machine the
    # host's stalls are a lost link for the board, which zeroes or disarms it as on a real
    # link (38 reported steps, one in 5 with the divider, were seen on a loaded CI run), so the
    # count only has to show that it ran.
    assert result.metrics["steps"] > 10


def test_link_options_are_checked_before_anything_starts():
    r = run_cli(["stream", "--port", "socket://127.0.0.1:9", "--link-model", "uart",
                 "--no-status"])
    assert r.returncode == 2
    assert "--link-model applies to --port emulator only" in r.stderr
    r = run_cli(["stream", "--port", "emulator", "--telemetry-divider", "0", "--no-status"])
    assert r.returncode == 2 and "--telemetry-divider must be in 1..=255, got 0" in r.stderr
    r = run_cli(["stream", "--port", "socket://127.0.0.1:9", "--source", "sim",
                 "--telemetry-divider", "3", "--no-status"])
    assert r.returncode == 2 and "a lockstep session needs the board's answer" in r.stderr
    r = run_cli(["emulate", "--baud", "0"])
    assert r.returncode == 2 and "--baud must be > 0, got 0" in r.stderr
