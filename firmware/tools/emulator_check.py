#!/usr/bin/env python3
"""End-to-end check of the firmware's emulator image through its link UART.

Boots ``firmware/out/emulator/omniadrc.elf`` in QEMU (netduinoplus2, USART1 on a loopback TCP
port), speaks the wire protocol with the core's own encoder/decoder (``omniadrc._native``, the
pyo3 module: no second implementation of the format) and checks the firmware's behaviour:
acknowledgements and refusal reasons, one telemetry per pose, the imposed delay (``applied`` is
the command of ``delay_samples`` steps earlier), the closed loop through a kinematic plant,
pose gating (duplicates, NaN), CRC errors and resynchronisation, steps on the pose timestamps'
sample grid (a lost frame does not shift the reference), occlusion (ridden through for 100 ms,
then zero command, disarmed at 150 ms), link silence (the board's own safety reports: zero
command at 50 ms, disarmed at 150 ms, on QEMU's virtual time) and a pose arriving after a
150 ms gap of its timestamps finding the board disarmed.

    python firmware/tools/emulator_check.py [--image ELF] [--steps N]

``tests/test_firmware_link_check.py`` runs the same checks under pytest (``make test``).

Prints ``PASS``/``FAIL`` lines and ``N passed, N failed``; exits 0 when all passed. The plant
here is a test oracle (forward Euler of ξ̇ = R(ψ) U), not control code.
"""

from __future__ import annotations

import argparse
import math
import os
import secrets
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "python"))

try:
    from omniadrc import _native as native
    from omniadrc.link.emulator import die_with_parent
    from omniadrc.link.qemu import ICOUNT as QEMU_ICOUNT
    from omniadrc.link.qemu import qemu_command
except ImportError as error:  # pragma: no cover - environment problem, not a test result
    sys.exit(f"emulator_check: the native module is not built ({error}); run `make develop`")

TS = 0.005
DELAY = 40
#: State flag bits, from the core's protocol module (no second copy of the format here).
_F = native.STATE_FLAGS
ARMED, RUNNING = _F["armed"], _F["running"]
LINK_OK, ZERO_COMMAND = _F["link_ok"], _F["zero_command"]
OCCLUDED, LINK_LOST_DISARMED = _F["occluded"], _F["link_lost_disarmed"]
EMULATOR, STEP_COST_INSTRUCTIONS = _F["emulator"], _F["step_cost_instructions"]
SAFETY_REPORT, CONFIGURED = _F["safety_report"], _F["configured"]
KEYED = _F["keyed"]
#: QEMU's instruction counting with idle time in real time (``sleep=on``): with ``sleep=off``
#: virtual time jumps to the next timer deadline whenever the guest idles, so the board would
#: see the host's thinking time as link silence of arbitrary length.
ICOUNT = QEMU_ICOUNT["instructions"]


def paper_config(**changes: object) -> dict:
    config = {
        "delay_samples": DELAY,
        "extended_states": 5,
        "discretization": "exact",
        "controller": "proposed",
        "predictor_stages": 0,
        "sample_time": TS,
        "damping": 1.0,
        "natural_frequency": 2.0,
        "extra_pole": 20.0,
        "tracking_gain": [1.5, 1.5, 1.5],
        "max_vx": 0.4,
        "max_vy": 0.4,
        "max_w": 3.5,
        "max_wheel_speed": 0.0,
        "wheel_radius": 0.05,
        "base_radius": 0.15,
        "wheel_angle": math.pi / 6,
        "speed_kp": 0.0,
        "speed_ki": 0.0,
        "speed_ff": 0.05,
        "telemetry_divider": 1,
        "delay_estimation": None,
        # The paper's law: sub-predictor gain 3 1/s, every Taylor term, no filters, the
        # exponential error prediction, the curve from t = 0.
        "stage_gain": [3.0, 3.0, 3.0],
        "predictor": {"terms": [6, 6, 6], "filter_bandwidth": [0.0, 0.0, 0.0],
                      "outer_bandwidth": [0.0, 0.0, 0.0], "oscillator": 0.0},
        "error_prediction": "exponential",
        "blend_start": None,
        "command_filter": 0.0,
    }
    config.update(changes)
    return config


class Link:
    """Frames over the emulator's TCP serial port."""

    def __init__(self, port: int, key: bytes | None) -> None:
        #: Signs every frame (the core's link authentication, with the board's key).
        self.auth = native.LinkAuth(key)
        deadline = time.monotonic() + 10
        while True:
            try:
                self.sock = socket.create_connection(("127.0.0.1", port), timeout=5)
                self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)
        self.decoder = native.FrameDecoder("board")
        self.pending: list[dict] = []
        #: Frames skipped while waiting for a particular one (safety reports, late answers).
        self.other: list[dict] = []
        self.cmd_seq = 0
        self.seq = 0
        self.time_us = 0
        self.hb_seq = 0

    def send(self, message: dict) -> None:
        self.sock.sendall(self.auth.encode(message))

    def receive(self, timeout: float = 2.0) -> dict | None:
        deadline = time.monotonic() + timeout
        while not self.pending:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self.sock.settimeout(left)
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                return None
            self.pending.extend(self.decoder.feed(data))
        return self.pending.pop(0)

    def receive_where(self, want, timeout: float = 2.0) -> dict | None:
        """The first frame for which ``want`` is true within ``timeout`` s; the frames before
        it go to ``other``."""
        deadline = time.monotonic() + timeout
        while True:
            m = self.receive(max(0.0, deadline - time.monotonic()))
            if m is None or want(m):
                return m
            self.other.append(m)

    def answer(self, timeout: float = 2.0) -> dict | None:
        """The telemetry answering the newest pose sent."""
        seq = self.seq
        return self.receive_where(
            lambda m: m["type"] == "telemetry" and m["pose_seq"] == seq, timeout
        )

    def hello(self, host_nonce: int, virtual_time: bool) -> dict | None:
        """Opens a session; the board's ``session`` reply."""
        self.send({"type": "hello", "host_nonce": host_nonce, "virtual_time": virtual_time})
        reply = self.receive_where(
            lambda m: m["type"] == "session" and m["host_nonce"] == host_nonce
        )
        if reply is not None and reply["accepted"] and not self.auth.accept_reply(reply):
            return None
        return reply

    def status(self) -> dict | None:
        """The board's ``status`` report."""
        self.send({"type": "status_request", "seq": 99})
        return self.receive_where(lambda m: m["type"] == "status" and m["seq"] == 99)

    def tick(self, dt_us: int = 1000) -> dict | None:
        """A time-only frame: a heartbeat carrying the host's clock ``dt_us`` later, and its
        echo (the board applies its rules, and sends any report they cause, before it)."""
        self.time_us += dt_us
        self.hb_seq += 1
        seq = self.hb_seq
        self.send({"type": "heartbeat", "seq": seq, "host_time_us": self.time_us})
        return self.receive_where(lambda m: m["type"] == "heartbeat_echo" and m["seq"] == seq)

    def quiet(self, wait: float = 0.2) -> list[dict]:
        """Everything that arrives within `wait` seconds."""
        got = []
        while (m := self.receive(wait)) is not None:
            got.append(m)
        return got

    def command(
        self, message: dict, cmd_seq: int | None = None, timeout: float = 2.0
    ) -> dict | None:
        if cmd_seq is None:
            self.cmd_seq += 1
            cmd_seq = self.cmd_seq
        self.send({**message, "cmd_seq": cmd_seq})
        return self.receive_where(
            lambda m: m["type"] == "ack" and m["cmd_seq"] == cmd_seq, timeout
        )

    def pose(
        self,
        x: float,
        y: float,
        psi: float,
        valid: bool = True,
        dt_us: int = 5000,
        seq: int | None = None,
    ) -> None:
        if seq is None:
            self.seq += 1
            seq = self.seq
        self.time_us += dt_us
        self.send(
            {
                "type": "pose",
                "seq": seq,
                "host_time_us": self.time_us,
                "x": x,
                "y": y,
                "psi": psi,
                "valid": valid,
            }
        )


class Checks:
    """The checks' tally; ``failures``: the names of the failed ones."""

    def __init__(self) -> None:
        self.passed = 0
        self.failed = 0
        self.failures: list[str] = []

    def check(self, name: str, ok: bool, detail: object = "") -> bool:
        if ok:
            self.passed += 1
            print(f"PASS {name}")
        else:
            self.failed += 1
            self.failures.append(name)
            print(f"FAIL {name}: {detail}")
        return ok


def reason(ack: dict | None) -> str | None:
    return ack["reason"] if ack and ack.get("type") == "ack" else None


def plant_step(x: list[float], u: list[float]) -> None:
    """ξ ← ξ + ∫ R(ψ) U dt over one sample (20 Euler sub-steps): the test's plant."""
    h = TS / 20
    for _ in range(20):
        s, c = math.sin(x[2]), math.cos(x[2])
        x[0] += h * (c * u[0] - s * u[1])
        x[1] += h * (s * u[0] + c * u[1])
        x[2] += h * u[2]


def reference(t: float) -> tuple[float, float]:
    """The paper's experiment curve (x*, y*), for the tracking check."""
    w = 2 * math.pi / 25
    return 0.5 * math.cos(w * t), 0.5 * math.sin(2 * w * t)


def run_checks(link: Link, steps: int, c: Checks) -> None:
    # QEMU drops bytes that reach USART1 before the firmware enabled it, so the first
    # request may go unanswered: retry, as a host does after opening the port.
    first = None
    for _ in range(20):
        link.send({"type": "status_request", "seq": 77})
        first = link.receive(0.25)
        if first is not None:
            link.quiet(0.1)  # a late answer to an earlier try
            break
    c.check(
        "status_answer_keyed",
        bool(first)
        and first["type"] == "status"
        and first["seq"] == 77
        and first["state_flags"] & EMULATOR
        and first["state_flags"] & KEYED,
        first,
    )

    # Sessions: every command but disarm needs one (without a session there is no session
    # key: such a frame is refused unanswered and counted); the lockstep checks below are on
    # the host's (virtual) time.
    c.check("arm_without_session_unanswered", link.command({"type": "arm"}, timeout=0.5) is None)
    c.check("disarm_without_session_ok", reason(link.command({"type": "disarm"})) == "ok")
    status = link.status()
    c.check(
        "status_before_any_session",
        bool(status) and status["session_nonce"] == 0 and status["sessions"] == 0
        and status["last_safety_event"] is None and not status["state_flags"] & ARMED
        and status["counters"]["unauthenticated_frames"] == 1,
        status,
    )
    reply = link.hello(0x5E55_0001, virtual_time=True)
    c.check("hello_accepted", bool(reply) and reply["accepted"] and reply["boot_nonce"] != 0, reply)
    boot = reply["boot_nonce"] if reply else None
    c.check("arm_refused_not_configured", reason(link.command({"type": "arm"})) == "not_configured")
    c.check(
        "config_delay_too_long",
        reason(link.command({"type": "set_config", "config": paper_config(delay_samples=300)}))
        == "delay_too_long",
    )
    c.check(
        "config_invalid_nan",
        reason(
            link.command({"type": "set_config", "config": paper_config(sample_time=float("nan"))})
        )
        == "invalid_config",
    )
    c.check(
        "config_stages_must_divide_delay",
        reason(
            link.command(
                {
                    "type": "set_config",
                    "config": paper_config(controller="sub-predictors", predictor_stages=7),
                }
            )
        )
        == "invalid_config",
    )
    c.check(
        "config_accepted",
        reason(link.command({"type": "set_config", "config": paper_config()})) == "ok",
    )
    c.check("arm_refused_link_down", reason(link.command({"type": "arm"})) == "link_down")
    c.check(
        "start_refused_not_armed",
        reason(
            link.command(
                {
                    "type": "start_trajectory",
                    "start_time_us": 0,
                    "trajectory": {"kind": "paper_experiment"},
                    "initial_estimate": None,
                }
            )
        )
        == "not_armed",
    )

    x = [0.55, 0.061, 0.3]
    link.pose(*x)
    idle = link.answer()
    c.check(
        "idle_pose_answered_without_motion",
        bool(idle)
        and idle["type"] == "telemetry"
        and idle["applied"] == [0.0, 0.0, 0.0]
        and not idle["state_flags"] & ARMED,
        idle,
    )

    arm = link.command({"type": "arm"})
    c.check("arm_accepted", reason(arm) == "ok", arm)
    again = link.command({"type": "arm"}, cmd_seq=link.cmd_seq)
    c.check("repeated_command_same_ack", reason(again) == "ok", again)
    c.check("arm_twice_refused", reason(link.command({"type": "arm"})) == "already_armed")
    reused = link.command({"type": "stop"}, cmd_seq=link.cmd_seq)
    c.check("cmd_seq_reused_refused", reason(reused) == "cmd_seq_reused", reused)
    busy = link.hello(0x5E55_0002, virtual_time=True)
    c.check(
        "second_host_refused_while_armed",
        bool(busy) and not busy["accepted"] and busy["reason"] == "session_busy"
        and busy["boot_nonce"] == boot,
        busy,
    )
    start = link.command(
        {
            "type": "start_trajectory",
            "start_time_us": 0,
            "trajectory": {"kind": "paper_experiment"},
            "initial_estimate": [0.5, 0.0, 0.0],
        }
    )
    c.check("start_accepted", reason(start) == "ok", start)

    # Lockstep: pose → telemetry → plant advances by the applied command.
    commands: list[list[float]] = []
    steps_ok = delay_ok = True
    costs = []
    late_error = 0.0
    began = time.monotonic()
    for k in range(steps):
        link.pose(*x)
        t = link.answer()
        if not t or t["type"] != "telemetry":
            c.check("lockstep_telemetry", False, f"step {k}: {t}")
            return
        running = bool(t["state_flags"] & RUNNING)
        steps_ok &= t["step"] == k and t["pose_seq"] == link.seq and running
        commands.append(t["command"])
        expected = commands[k - DELAY] if k >= DELAY else [0.0, 0.0, 0.0]
        delay_ok &= t["applied"] == expected
        costs.append(t["step_cost"])
        plant_step(x, t["applied"])
        if k >= steps - 200:
            rx, ry = reference((k + 1) * TS)
            late_error = max(late_error, abs(x[0] - rx), abs(x[1] - ry))
    elapsed = time.monotonic() - began
    c.check("lockstep_one_telemetry_per_pose", steps_ok)
    c.check("applied_is_command_delay_samples_ago", delay_ok)
    c.check(
        "step_cost_reported",
        all(v > 0 for v in costs) and bool(t["state_flags"] & STEP_COST_INSTRUCTIONS),
        costs[:5],
    )
    c.check("closed_loop_tracks", late_error < 0.03, f"max |e| over the last 1 s = {late_error}")
    print(
        f"  lockstep: {steps} steps in {elapsed:.1f} s ({steps / elapsed:.0f} steps/s); "
        f"step_cost (instructions with -icount) median {sorted(costs)[len(costs) // 2]}"
    )

    # Pose gating: a duplicate and a NaN pose are not used (no answer) and are counted.
    link.other.clear()
    link.pose(*x, seq=link.seq, dt_us=0)
    link.pose(float("nan"), 0.0, 0.0)
    link.pose(*x)
    t = link.answer()
    c.check("bad_poses_not_answered", link.other == [], link.other)
    c.check(
        "bad_poses_counted",
        bool(t) and t["counters"]["stale_poses"] == 1 and t["counters"]["rejected_poses"] == 1,
        t and t["counters"],
    )

    # A corrupted frame is counted and the next one decodes. The counters are compared with
    # the last telemetry's, not with zero: the first status request above may have reached
    # the USART while the firmware was enabling it, and the tail of that frame is then (rightly)
    # counted as one bad frame of up to 23 bytes before this check.
    before = t["counters"] if t else {}
    frame = bytearray(native.encode_host({"type": "heartbeat", "seq": 5, "host_time_us": 0}))
    frame[3] ^= 0x40
    link.sock.sendall(bytes(frame))
    link.pose(*x)
    t = link.answer()

    def grew(name: str) -> int:
        return t["counters"][name] - before.get(name, 0) if t else -1

    c.check(
        "corrupted_frame_counted_then_resync",
        bool(t)
        and t["type"] == "telemetry"
        and grew("crc_errors") + grew("decode_errors") == 1
        and grew("dropped_bytes") == len(frame) - 1,  # all but the closing delimiter
        t and (before, t["counters"]),
    )

    c.check(
        "config_busy_while_running",
        reason(link.command({"type": "set_config", "config": paper_config()})) == "busy",
    )

    # A lost frame (seq and time jump by two samples): the step index follows the timestamp.
    link.pose(*x)
    before = link.answer()
    link.seq += 1
    link.pose(*x, dt_us=10_000)
    after = link.answer()
    c.check(
        "lost_frame_does_not_shift_the_reference",
        bool(before and after) and after["step"] == before["step"] + 2,
        (before and before["step"], after and after["step"]),
    )

    # Occlusion: occluded samples on schedule, ridden through for 100 ms.
    link.pose(*x)
    link.answer()
    flags_at = {}
    for i in range(1, 21):  # 5 … 100 ms after the last measured pose
        link.pose(0.0, 0.0, 0.0, valid=False)
        t = link.answer(0.5)
        if t:
            flags_at[i * 5] = t["state_flags"]
    link.pose(*x)
    t = link.answer()
    c.check(
        "occlusion_of_100ms_ridden_through",
        len(flags_at) == 20
        and all(
            f & (ARMED | RUNNING | OCCLUDED) == ARMED | RUNNING | OCCLUDED
            for f in flags_at.values()
        )
        and not any(f & ZERO_COMMAND for f in flags_at.values())
        and bool(t)
        and t["state_flags"] & (ARMED | RUNNING | ZERO_COMMAND) == ARMED | RUNNING,
        flags_at,
    )

    # Longer: zero command after 100 ms, disarmed at 150 ms after the last measured pose.
    flags_at = {}
    for i in range(1, 33):  # 5 … 160 ms
        link.pose(0.0, 0.0, 0.0, valid=False)
        t = link.answer(0.5)
        if t:
            flags_at[i * 5] = t["state_flags"]
    zero_ok = all(not f & ZERO_COMMAND for ms, f in flags_at.items() if ms <= 100) and all(
        f & ZERO_COMMAND for ms, f in flags_at.items() if ms > 100
    )
    c.check("occlusion_zero_command_after_100ms", zero_ok and len(flags_at) == 32, flags_at)
    disarmed = [ms for ms, f in flags_at.items() if f & LINK_LOST_DISARMED]
    c.check(
        "occlusion_disarmed_at_150ms",
        bool(disarmed) and min(disarmed) == 150 and not flags_at[160] & (ARMED | RUNNING),
        disarmed,
    )
    link.pose(*x)
    link.answer()
    c.check("stop_refused_not_running", reason(link.command({"type": "stop"})) == "not_running")
    rearm = link.command({"type": "arm"})
    c.check("rearm_after_link_loss", reason(rearm) == "ok", rearm)
    link.pose(*x)
    t = link.answer()
    c.check(
        "rearm_clears_link_lost",
        bool(t) and not t["state_flags"] & LINK_LOST_DISARMED and t["state_flags"] & ARMED,
        t,
    )

    # Link silence while running: the board reports the zero command and the disarm itself.
    # The emulator's safety clock is the host's: time-only frames (heartbeats, 1 ms apart)
    # carry it through the silence, as the real board's SysTick would.
    start = {"type": "start_trajectory", "start_time_us": 0,
             "trajectory": {"kind": "paper_experiment"}, "initial_estimate": [0.5, 0.0, 0.0]}
    c.check("restart_accepted", reason(link.command(start)) == "ok")
    for _ in range(20):
        link.pose(*x)
        t = link.answer()
    last_seq = link.seq
    link.other.clear()
    echoes = [link.tick(1000) for _ in range(160)]
    reports = [m for m in link.other if m["type"] == "telemetry"]
    zero = [r for r in reports if r["state_flags"] & ZERO_COMMAND and r["state_flags"] & ARMED]
    gone = [r for r in reports if not r["state_flags"] & ARMED]
    # The board acts 2 ms before each limit (RULE_LEAD_US): at 48 and 148 ms of host time.
    c.check(
        "silence_zero_command_reported_at_50ms",
        all(echoes) and len(zero) == 1 and zero[0]["pose_seq"] == last_seq
        and zero[0]["state_flags"] & SAFETY_REPORT and zero[0]["step_cost"] == 48_000
        and not zero[0]["state_flags"] & LINK_OK and zero[0]["applied"] == [0.0, 0.0, 0.0],
        reports,
    )
    c.check(
        "silence_disarm_reported_at_150ms",
        len(gone) == 1 and gone[0]["state_flags"] & LINK_LOST_DISARMED
        and gone[0]["state_flags"] & SAFETY_REPORT
        and not gone[0]["state_flags"] & RUNNING and gone[0]["step_cost"] == 148_000,
        reports,
    )
    # The echo that follows each report already shows its state.
    after_zero = echoes[47]
    after_gone = echoes[147]
    c.check(
        "silence_echo_after_report_shows_state",
        bool(after_zero and after_gone)
        and after_zero["state_flags"] & (ARMED | ZERO_COMMAND) == ARMED | ZERO_COMMAND
        and not after_gone["state_flags"] & ARMED,
        (after_zero, after_gone),
    )
    link.pose(*x, dt_us=400_000)
    t = link.answer()
    c.check(
        "silence_stays_disarmed_when_poses_return",
        bool(t) and not t["state_flags"] & (ARMED | RUNNING) and t["state_flags"] & LINK_OK
        and t["state_flags"] & LINK_LOST_DISARMED,
        t,
    )

    # A pose whose timestamp is 200 ms after the last one (sent at once, so only the pose
    # clock sees the gap) finds the board disarmed, and is not used.
    c.check("rearm_again", reason(link.command({"type": "arm"})) == "ok")
    c.check("restart_again", reason(link.command(start)) == "ok")
    for _ in range(5):
        link.pose(*x)
        link.answer()
    link.pose(*x, dt_us=200_000)
    t = link.answer()
    c.check(
        "pose_after_150ms_gap_finds_board_disarmed",
        bool(t) and not t["state_flags"] & (ARMED | RUNNING)
        and t["state_flags"] & LINK_LOST_DISARMED and t["applied"] == [0.0, 0.0, 0.0],
        t,
    )
    c.check("disarm_accepted", reason(link.command({"type": "disarm"})) == "ok")

    # A new host (a restart): a new session, its poses numbered and timed from scratch, and
    # real-time stamps this time. The board forgot the old gate and configuration.
    reply = link.hello(0x5E55_0003, virtual_time=False)
    c.check("new_session_after_disarm", bool(reply) and reply["accepted"], reply)
    link.seq = 0
    link.time_us = 1_000
    link.pose(*x)
    t = link.answer()
    c.check(
        "new_session_forgets_gate_and_config",
        bool(t) and t["pose_seq"] == 1 and not t["state_flags"] & CONFIGURED,
        t,
    )
    c.check("config_again", reason(link.command({"type": "set_config",
                                                 "config": paper_config()})) == "ok")
    link.pose(*x)
    link.answer()
    c.check("arm_new_session", reason(link.command({"type": "arm"})) == "ok")
    c.check("start_new_session", reason(link.command(start)) == "ok")
    for _ in range(5):
        link.pose(*x)
        link.answer()
    # A forged pose with an absurd seq is refused and does not lock the board.
    link.pose(*x, seq=0xFFFF_FFFE)
    link.pose(*x)
    t = link.answer()
    c.check(
        "absurd_seq_does_not_lock_the_board",
        bool(t) and t["state_flags"] & (ARMED | RUNNING) == ARMED | RUNNING,
        t,
    )
    # In a real-time session the emulated board's clock runs on by itself, as a board's
    # timer: a host that falls silent (killed) is disarmed 150 ms after its last pose.
    link.other.clear()
    reports = [m for m in link.quiet(0.5) if m["type"] == "telemetry"]
    gone = [r for r in reports if not r["state_flags"] & ARMED]
    c.check(
        "real_time_session_silent_host_disarmed_at_150ms",
        len(gone) == 1 and gone[0]["state_flags"] & (LINK_LOST_DISARMED | SAFETY_REPORT)
        == LINK_LOST_DISARMED | SAFETY_REPORT
        and 148_000 <= gone[0]["step_cost"] <= 149_500,
        reports,
    )
    status = link.status()
    c.check(
        "status_reports_session_and_last_safety_event",
        bool(status) and status["session_nonce"] == 0x5E55_0003 and status["sessions"] == 2
        and status["boot_nonce"] == boot and not status["state_flags"] & ARMED
        and status["last_safety_event"] is not None
        and status["last_safety_event"]["kind"] == "disarm"
        and status["counters"]["rejected_poses"] >= 1,
        status,
    )


def check_image(image: Path, steps: int = 2000, icount: bool = True) -> Checks:
    """Boots ``image`` in QEMU (the project's one command line, ``omniadrc.link.qemu``) and
    runs every check against it; the results (QEMU is stopped however the checks end, and its
    console is printed)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    log = tempfile.NamedTemporaryFile(prefix="omniadrc-qemu-", suffix=".log", delete=False)
    # A fresh link key for this board, in its key sector and on the host's side.
    key_dir = tempfile.TemporaryDirectory(prefix="omniadrc-key-")
    key = secrets.token_bytes(native.LINK_KEY_LEN)
    key_file = Path(key_dir.name) / "link.key"
    key_file.write_bytes(key)
    # QEMU stops with this process, however it ends (see omniadrc.link.emulator).
    command = qemu_command(str(image), port, ICOUNT if icount else None, key_file=str(key_file))
    qemu = subprocess.Popen(
        [*die_with_parent(), *command],
        stdin=subprocess.DEVNULL,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    c = Checks()
    try:
        link = Link(port, key)
        run_checks(link, steps, c)
    finally:
        qemu.terminate()
        qemu.wait(timeout=10)
        key_dir.cleanup()
        log.close()
        console = Path(log.name).read_text(errors="replace").strip()
        if console:
            print("  firmware console:", console.replace("\n", " | "))
        os.unlink(log.name)
    return c


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--image", default=str(ROOT / "firmware/out/emulator/omniadrc.elf"))
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument(
        "--no-icount",
        action="store_true",
        help="run QEMU on wall-clock virtual time (step_cost then not exact)",
    )
    args = parser.parse_args()
    if not Path(args.image).is_file():
        sys.exit(
            f"emulator_check: no image {args.image} (scripts/firmware.sh build --board emulator)"
        )
    c = check_image(Path(args.image), args.steps, icount=not args.no_icount)
    print(f"{c.passed} passed, {c.failed} failed")
    return 0 if c.failed == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
