"""One ``stream`` session: link health, configuration, arming, the trajectory, a clean stop.

Sequence (:meth:`Session.run`):

0. **Session.** ``hello`` with a fresh random ``host_nonce`` (and ``virtual_time`` in
   lockstep), repeated until the board answers ``session``. The board then forgets the pose
   gate, the command history and the configuration of any earlier session, so a host that
   restarted (Ctrl-C, ``kill -9``, a lost link) starts afresh. The board refuses while it is
   armed under another session (:class:`LinkError` saying so): a second host cannot take over
   a moving robot.
1. **Pre-roll.** Poses are sent (the robot's initial pose for ``--source sim``, live samples
   otherwise) with a heartbeat every ``heartbeat_interval``. The link is **healthy** when, for
   ``healthy_s`` seconds without a break, the poses got their telemetry (at most one missing
   reply tolerated; with a live source an answer to a pose sent within the last
   :data:`PREROLL_ANSWER_WINDOW_S` counts, so a slow return path passes), heartbeats were
   echoed, no frame from the board failed to decode and the port was not lost. No answer for
   ``connect_timeout`` s is an error that says what to check.
2. **Configure** (``set_config`` from the scenario), **arm**, **start** the trajectory. Every
   command is retried with the same ``cmd_seq`` until acknowledged (``ack_retries`` times
   ``ack_timeout``); a refusal raises :class:`BoardRefused` with the board's reason.
3. **Run** for the duration: with the simulated robot in lockstep (pose k → the board's
   telemetry for pose k → the plant advances one T_s with the board's ``applied`` command, held
   when no answer is due; the plant adds τ_plant − τ_board when the scenario's plant delay
   differs from the board's, see :mod:`omniadrc.link.sources`), or at the source's own rate.
   Faults (``--faults``) act in this phase only (but ``rx-delay``, a slow return path, for
   the whole session; see :mod:`omniadrc.link.faults`). The board disarming itself (link loss) is
   recorded, never re-armed automatically.
   **Blackouts.** A blackout cuts every pose and command, but the host keeps sending
   **time-only frames** (heartbeats carrying its clock, ``host_time_us``; never a pose) past
   the fault injector. The emulated board's safety clock is the host's clock (see
   ``firmware/README.md``, "Which clock measures the 50 / 150 ms"): these frames are what
   carries its time through the blackout, so its rules fire at 50 / 150 ms of the host's time,
   and a lockstep run gives the same figures however slowly the host or QEMU runs. In
   lockstep, each blackout step sends heartbeats at 1 ms steps of robot time up to that step's
   time and waits for the echo of the last one; the board applies its rules before it echoes,
   so every safety report up to that time has arrived, and the plant gets the ``applied``
   command it reports (zero once the board zeroed its command or disarmed). A real board's
   own timer runs on in wall time, so with one the lockstep also keeps the robot's pace in wall
   time during a blackout.
4. **Stop and disarm**, each acknowledged, on the end of the duration, Ctrl-C, ``SIGTERM`` or
   ``SIGHUP`` (the command line turns them into the same unwinding) or an error (a pose
   source's included), from the moment ``arm`` was sent (Ctrl-C while arming included). A
   second Ctrl-C during this sends ``stop`` and ``disarm`` once more, unacknowledged, and
   leaves at once. Then the acknowledgements still owed are awaited (≤ 1 s) for
   ``acks_lost``.

Garbage collection: a real-time session's loop must not stall. In a long-lived process (a
notebook, a test run) a full collection of the interpreter's heap takes 100–300 ms, longer
than the board's 150 ms to disarm a silent host. :meth:`Session.run` therefore freezes the
objects that exist when it starts (``gc.freeze``: no collection scans them again) and
unfreezes them at its end, so a collection during the session only looks at what the session
allocated.

Link budget: the poses the board answers one by one outside the trajectory (pre-roll, while a
command waits, after the stop) go at a pace whose answers fit the baud rate, and the
telemetry divider is chosen from it (see ``docs/link.md``).

Safety reports: telemetry frames the board sends on its own when it zeroes the command or
disarms, marked by the state flag ``safety_report`` (``STATE_FLAGS["safety_report"]``); their
``pose_seq`` repeats an already accepted pose, so they are never taken as a pose's answer (no
round-trip time, no inter-arrival sample), and their ``step_cost`` is the board's time since the
last valid pose, µs. The ``safety.blackouts`` entries of the result take ``zero_command_ms`` and
``disarm_ms`` from these reports (see :meth:`BlackoutRecord.result`).

Clocks: pose timestamps (``host_time_us``) are the host's monotonic clock for live sources; for
the simulated robot they are its own time k·T_s (µs) plus the pre-roll, and for a lockstep
replay (``--replay-speed 0``) the log's own times, so a lockstep run does not depend on host
timing (the emulator's safety clock follows these timestamps and the
heartbeats' ``host_time_us``, on the same time base).
"""

from __future__ import annotations

import gc
import math
import secrets
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from omniadrc import _native
from omniadrc.link.errors import BoardRefused, LinkError
from omniadrc.link.faults import FaultInjector, FaultSpec, check_receive_side
from omniadrc.link.linkmodel import hold_pose_interval, telemetry_divider_for
from omniadrc.link.logfile import LogWriter, percentile_summary
from omniadrc.link.serial_link import LinkEvent, Received, SerialLink
from omniadrc.link.sources import RealtimeSource, Sample, SimSource

FLAGS = _native.STATE_FLAGS
#: ``step_cost`` of a safety report when the board knows no valid pose to measure from.
REPORT_NO_VALID_POSE = 0xFFFF_FFFF
#: Host-time step of the time-only frames sent during a lockstep blackout, µs: the real
#: board checks its rules every millisecond (SysTick), so the emulated board sees the same
#: granularity.
BLACKOUT_TICK_US = 1000
#: Pre-roll with a live source: the link is answering when a pose sent within this many
#: seconds got its telemetry (a board configured earlier answers every
#: ``telemetry_divider``-th; a slow return path answers late): round trips up to it pass.
PREROLL_ANSWER_WINDOW_S = 0.5


@dataclass
class StreamOptions:
    """Settings of a session (times in seconds)."""

    duration: float | None = None
    healthy_s: float = 1.0
    connect_timeout: float = 10.0
    ack_timeout: float = 0.25
    ack_retries: int = 20
    reply_timeout: float = 0.25
    #: In lockstep the board owes an answer to every pose its gate accepts (the host's shadow
    #: of the gate says which), and the run must not depend on how fast anything runs, so the
    #: host waits this long (s) before it counts the answer as missing: a dead link, not a slow
    #: machine.
    lockstep_reply_timeout: float = 10.0
    heartbeat_interval: float = 0.05
    reconnect_timeout: float = 10.0
    #: Telemetry every n-th pose; ``None``: chosen from the link's baud rate
    #: (:func:`omniadrc.link.linkmodel.telemetry_divider_for`; 1 in lockstep, where the pace
    #: is the round trip's and the plant needs every answer).
    telemetry_divider: int | None = None
    speed_kp: float = 0.0
    speed_ki: float = 0.0
    speed_ff: float = 0.1
    status: bool = True


# -- scenario → wire ---------------------------------------------------------------------------
#
# The mapping itself is the simulator's (``omniadrc_sim::board``, through
# ``_native.board_setup``): the same delay rounding, sub-predictor stages and reference as a
# simulation of the scenario (the automatic predictor resolved, the blended start and the
# error prediction carried), and an error naming the one simulation-only setting.


def board_setup(scenario: dict[str, Any], options: StreamOptions | None = None) -> dict[str, Any]:
    """``{"config", "trajectory", "initial_estimate"}`` of a scenario for the board: the
    ``set_config`` body and the ``start_trajectory`` fields (``_native.board_setup``).
    ``ValueError`` naming the field for what the board cannot run (the delay-estimation
    oracle)."""
    o = options or StreamOptions()
    return _native.board_setup(
        scenario, speed_kp=o.speed_kp, speed_ki=o.speed_ki, speed_ff=o.speed_ff,
        telemetry_divider=o.telemetry_divider or 1,
    )


def board_config(scenario: dict[str, Any], options: StreamOptions) -> dict[str, Any]:
    """The ``set_config`` body for a scenario (see :func:`board_setup`)."""
    return dict(board_setup(scenario, options)["config"])


# -- bookkeeping -----------------------------------------------------------------------------


@dataclass
class BlackoutRecord:
    """What the board did around one blackout window.

    ``zero_command`` and ``disarm`` are the first telemetry showing each event after the
    blackout began: a safety report (``report`` true, ``since_valid_us`` = its ``step_cost``,
    the board's own time since the last valid pose) or, when no report came, the answer to a
    pose.
    ``armed_at_start`` is whether the board was armed and running when the blackout began
    (``None`` until it begins)."""

    start: float
    duration: float
    last_valid: dict[str, Any] | None = None
    zero_command: dict[str, Any] | None = None
    disarm: dict[str, Any] | None = None
    rearmed_by_board: bool = False
    armed_at_start: bool | None = None

    def result(self, host_clock: bool) -> dict[str, Any]:
        """The blackout's entry of ``safety.blackouts``.

        ``zero_command_ms`` and ``disarm_ms``: the board's time from the last valid pose to
        the zero command and to the disarm. From the board's safety reports (their
        ``step_cost``, µs on its safety clock; ``"measured_by": "safety_report"``); without
        a report, from the first pose answer showing the event, as a timestamp difference
        (``host_time_us`` on the emulator, ``board_time_us`` on a board: ``"pose_reply"``, an
        upper bound); ``clock`` names the clock (``board_safety_clock`` for reports).
        ``None`` when the event did not happen, and both ``None`` with
        ``armed_at_start`` false when the board was already disarmed (or not running) as the
        blackout began, e.g. a second blackout after a first one disarmed it: there is no
        last valid pose to measure from, and nothing left to stop. ``stayed_disarmed``: the
        board was disarmed (by this blackout or before it) and did not arm again on its own."""

        def delta(ev: dict[str, Any] | None) -> float | None:
            if ev is None or self.last_valid is None or not self.armed_at_start:
                return None
            if ev.get("report"):
                since = ev["since_valid_us"]
                return None if since is None else since / 1000.0
            key = "host_time_us" if host_clock else "board_time_us"
            return (ev[key] - self.last_valid[key]) / 1000.0

        events = [ev for ev in (self.zero_command, self.disarm) if ev is not None]
        reported = bool(events) and all(ev.get("report") for ev in events)
        disarmed = self.disarm is not None or self.armed_at_start is False
        return {
            "start_s": self.start,
            "duration_s": self.duration,
            "armed_at_start": bool(self.armed_at_start),
            "zero_command_ms": delta(self.zero_command),
            "disarm_ms": delta(self.disarm),
            "measured_by": None if not events or not self.armed_at_start
            else "safety_report" if reported else "pose_reply",
            "clock": "board_safety_clock" if reported
            else "host_timestamps" if host_clock else "board_timer",
            "stayed_disarmed": disarmed and not self.rearmed_by_board,
        }


@dataclass
class SessionResult:
    """What :meth:`Session.run` returns (also written as the log's summary)."""

    metrics: dict[str, Any]
    link: dict[str, Any]
    safety: dict[str, Any]
    timing: dict[str, Any]
    counts: dict[str, Any]
    events: list[dict[str, Any]] = field(default_factory=list)
    interrupted: bool = False
    run: dict[str, Any] = field(default_factory=dict)

    def as_json(self) -> dict[str, Any]:
        """The ``--json`` object: the metric keys of ``simulate --json`` plus ``link``,
        ``safety``, ``timing``."""
        out = dict(self.metrics)
        out["link"] = self.link
        out["safety"] = self.safety
        out["timing"] = self.timing
        out["interrupted"] = self.interrupted
        return out


class Session:
    """A session on an open :class:`SerialLink` (see the module documentation)."""

    def __init__(
        self,
        link: SerialLink,
        source: SimSource | RealtimeSource,
        scenario: dict[str, Any],
        options: StreamOptions | None = None,
        faults: FaultSpec | None = None,
        log: LogWriter | None = None,
        clock: Callable[[], float] = time.monotonic,
        view: Any = None,
    ) -> None:
        self.link = link
        self.source = source
        self.scenario = scenario
        self.options = options or StreamOptions()
        self.faults = faults or FaultSpec()
        self.injector = FaultInjector(self.faults)
        self.log = log
        #: The live view (``--view``/``--rrd``, an :class:`omniadrc.view.LiveView`) or
        #: ``None``; its hooks never raise.
        self.view = view
        self.clock = clock
        self.t0 = clock()
        self.lockstep = bool(getattr(source, "lockstep", False))
        #: Lockstep (the simulated robot, or a replay as fast as the board answers): the
        #: timestamps are the robot's (or the log's) time, not real time, and the emulated
        #: board's safety clock follows them.
        self.virtual_time = self.lockstep
        check_receive_side(self.faults, self.lockstep)
        self.ts = float(scenario["run"]["sample_time"])
        duration = self.options.duration
        if duration is None:
            duration = float(scenario["run"]["duration"])
        self.duration = duration
        self.steps = max(1, round(duration / self.ts))
        if self.lockstep and (self.options.telemetry_divider or 1) != 1:
            raise ValueError(
                f"--telemetry-divider {self.options.telemetry_divider}: a lockstep session "
                "needs the board's answer to every pose (the divider is 1 there)"
            )
        if self.options.telemetry_divider is None:
            divider = 1 if self.lockstep else telemetry_divider_for(link.baudrate, self.ts)
            self.options = replace(self.options, telemetry_divider=divider)
        #: Wall time between the poses sent outside the trajectory (pre-roll, while a command
        #: waits for its ack, after the stop), which the board answers one by one: a multiple
        #: of T_s whose answers fit the link (:func:`hold_pose_interval`).
        self.hold_interval = hold_pose_interval(link.baudrate, self.ts)
        link.on_event = self._on_link_event
        # the shadow of the board's decoder and pose gate (same Rust code as the firmware)
        self.shadow = _native.FrameDecoder("host", replay_check=True)
        self.gate = _native.PoseGate()
        self.seq = 0
        self.cmd_seq = 0
        self.hb_seq = 0
        self.hb_echoed = 0
        self.host_nonce = secrets.randbits(64) | 1
        self.session_reply: dict[str, Any] | None = None
        self.board_emulated = False
        self.pose_clock_us = 0
        self.acks: dict[int, dict[str, Any]] = {}
        self.tx_time: dict[int, float] = {}
        self.hb_time: dict[int, float] = {}
        self.replies: dict[int, dict[str, Any]] = {}
        self.pose_time_us: dict[int, int] = {}
        #: The valid poses sent, by ``seq`` (x m, y m, ψ rad): where a blended reference
        #: started (:func:`realtime_metrics`).
        self.sent_poses: dict[int, list[float]] = {}
        self.rtt: list[float] = []
        self.hb_rtt: list[float] = []
        self.arrivals: list[float] = []
        self.last_telemetry: dict[str, Any] | None = None
        self.first_counters: dict[str, int] | None = None
        self.run_counters: dict[str, int] | None = None
        self.rx_errors = 0
        self.frames_sent = 0
        self.run_frames_sent = 0
        self.poses_sent = 0
        self.missing_replies = 0
        self.expected_replies = 0
        self.expected_refusals = {"stale": 0, "rejected": 0}
        self.unexpected_used: list[int] = []
        self.corrupted_seqs: set[int] = set()
        self.bad_pose_seqs: set[int] = set()
        self.events: list[dict[str, Any]] = []
        self.armed_by_host = False
        #: ``arm`` was sent (acknowledged or not): every exit path from then on disarms.
        self.arm_sent = False
        self.disarm_requested = False
        #: The Ctrl-C / SIGTERM / SIGHUP that ended the session, if one did.
        self.interruption: KeyboardInterrupt | None = None
        #: Acknowledgements owed by the board (command frames its decoder will accept, by
        #: ``cmd_seq``) and received, for ``acks_lost``.
        self.acks_owed: dict[int, int] = {}
        self.acks_received: dict[int, int] = {}
        self.board_disarmed_at: float | None = None
        self.blackouts = [BlackoutRecord(w.start, w.duration) for w in self.faults.blackouts]
        self.last_valid_used: dict[str, Any] | None = None
        self.safety_reports: list[dict[str, Any]] = []
        self.report_applied: list[float] | None = None
        self._blackout: Any = None
        self._blackout_clock_us = 0
        self.run_t = 0.0
        self.run_start_us = 0
        self.running = False
        self._status: Any = None
        self._status_next = 0.0
        self._sent_in_window: list[float] = []
        self.series: dict[str, list[Any]] = {
            "t": [], "pose": [], "reference": [], "error": [], "applied": [], "measured": [],
            "command": [], "command_unsaturated": [], "estimate": [], "predicted_disturbance": [],
            # the board's delay estimate τ̂ (s) and its confidence (0..1), per step (NaN when
            # no telemetry answered the step); the names of ``simulate``'s series and of
            # ``view.DELAY_KEYS``
            "delay_estimate": [], "delay_confidence": [],
        }

    # -- time and logging ------------------------------------------------------------------

    def now(self) -> float:
        """Seconds since the session started (host monotonic)."""
        return self.clock() - self.t0

    def _log(self, kind: str, **fields: Any) -> None:
        if self.log is not None:
            self.log.write(kind, self.now(), **fields)

    def event(self, kind: str, detail: str = "") -> None:
        """Records a session event (log, status line)."""
        self.events.append({"t": self.now(), "event": kind, "detail": detail})
        self._log("event", event=kind, detail=detail)
        if self.view is not None:
            self.view.event(self.run_t, self.now(), kind, detail)
        if self._status is not None:
            self._status.write(f"[{self.now():8.3f} s] {kind}: {detail}")

    def _on_link_event(self, ev: LinkEvent) -> None:
        self.event(ev.kind, ev.detail)

    # -- sending ---------------------------------------------------------------------------

    def _send_frame(self, frame: bytes, kind: str, tags: list[str] | None = None) -> list[str]:
        """Sends one frame through the fault injector and the shadow decoder. Returns the
        injector's tags; the shadow's decoded messages go to :meth:`_expect`."""
        out = self.injector.process(frame, self.run_t)
        data = out.data
        if self.injector.enabled:
            self.run_frames_sent += len(out.chunks)
        self.frames_sent += 1
        for m in self.shadow.feed(data):
            self._expect(m)
        if data:
            self.link.write(data, frames=max(1, len(out.chunks)))
        return out.tags + (tags or [])

    def _expect(self, message: dict[str, Any]) -> None:
        """A message the board's decoder will accept: note the replies the board owes."""
        if "cmd_seq" in message:
            seq = message["cmd_seq"]
            self.acks_owed[seq] = self.acks_owed.get(seq, 0) + 1
            return
        if message["type"] != "pose":
            return
        verdict = self.gate.check(message)
        if verdict in ("measured", "occluded"):
            self.replies.setdefault(message["seq"], {"verdict": verdict})
            self.expected_replies += 1
        elif self.running:
            key = "stale" if verdict in ("duplicate", "older") else "rejected"
            self.expected_refusals[key] += 1

    def _pose_message(
        self, sample: Sample | None, pose: list[float] | None = None
    ) -> dict[str, Any]:
        self.seq += 1
        if sample is not None:
            x, y, psi, valid = sample.x, sample.y, sample.psi, sample.valid
        elif pose is not None:
            x, y, psi, valid = pose[0], pose[1], pose[2], True
        else:
            x = y = psi = math.nan
            valid = False
        return {
            "type": "pose", "seq": self.seq, "host_time_us": self.pose_clock_us,
            "x": float(x), "y": float(y), "psi": float(psi), "valid": bool(valid),
        }

    def send_pose(self, msg: dict[str, Any], phase: str) -> None:
        """Logs and sends a pose (pose faults first, then frame faults)."""
        mutated, tags = self.injector.mutate_pose(msg, self.run_t)
        if tags and any(not t.startswith("occluded") for t in tags):
            self.bad_pose_seqs.add(msg["seq"])
        frame = self.link.sign(mutated)
        self.tx_time[msg["seq"]] = self.clock()
        self.pose_time_us[msg["seq"]] = msg["host_time_us"]
        if mutated["valid"]:
            self.sent_poses[msg["seq"]] = [mutated["x"], mutated["y"], mutated["psi"]]
        tags = self._send_frame(frame, "pose", tags)
        if any(t.startswith(("flipped", "truncated", "garbage")) for t in tags):
            self.corrupted_seqs.add(msg["seq"])
        self.poses_sent += 1
        self._log("pose", msg=msg, fault=tags, phase=phase)
        if self.view is not None:
            self.view.pose(msg)
        self._sent_in_window.append(self.clock())

    def _host_time_us(self) -> int:
        """The host's clock for a heartbeat, µs, on the poses' time base: the robot's time in
        lockstep with it, the monotonic clock otherwise (never behind the newest pose's time)."""
        if self.virtual_time:
            return self.pose_clock_us
        return max(self.pose_clock_us, round(self.clock() * 1e6))

    def send_heartbeat(self, host_time_us: int | None = None, time_only: bool = False) -> int:
        """Sends a heartbeat (its echo measures the round-trip time) carrying the host's clock;
        returns its ``seq``. ``time_only``: a time-only frame during a blackout, sent past the
        fault injector (see the module documentation)."""
        self.hb_seq += 1
        if host_time_us is None:
            host_time_us = self._host_time_us()
        msg = {"type": "heartbeat", "seq": self.hb_seq, "host_time_us": int(host_time_us)}
        self.hb_time[self.hb_seq] = self.clock()
        frame = self.link.sign(msg)
        if time_only:
            self.frames_sent += 1
            self.link.write(frame)
            self._log("heartbeat", msg=msg, phase="blackout")
        else:
            self._send_frame(frame, "heartbeat")
        return self.hb_seq

    def advance_board_clock(self, until_us: int) -> None:
        """During a lockstep blackout: time-only frames every :data:`BLACKOUT_TICK_US` of host
        time up to ``until_us``, then waits (``lockstep_reply_timeout``) for the last one's
        echo, which the board sends after applying its rules (and any safety report they
        cause)."""
        start = self._blackout_clock_us
        ticks = max(1, -(-(until_us - start) // BLACKOUT_TICK_US))
        seq = 0
        for i in range(1, ticks + 1):
            seq = self.send_heartbeat(min(until_us, start + i * BLACKOUT_TICK_US), True)
        self._blackout_clock_us = until_us
        deadline = self.clock() + self.options.lockstep_reply_timeout
        while self.hb_echoed < seq and self.clock() < deadline:
            self.poll(max(0.0, deadline - self.clock()))

    # -- receiving -------------------------------------------------------------------------

    def handle(self, items: list[Received]) -> None:
        """Dispatches received messages."""
        for r in items:
            m = r.message
            self._log("rx", msg=m)
            kind = m["type"]
            if kind == "telemetry":
                self._on_telemetry(r.t, m)
            elif kind == "ack":
                self.acks[m["cmd_seq"]] = m
                self.acks_received[m["cmd_seq"]] = self.acks_received.get(m["cmd_seq"], 0) + 1
            elif kind == "session":
                if m["host_nonce"] == self.host_nonce and self.session_reply is None:
                    self._on_session_reply(m)
            elif kind == "heartbeat_echo":
                self.hb_echoed = max(self.hb_echoed, m["seq"])
                sent = self.hb_time.pop(m["seq"], None)
                if sent is not None:
                    self.hb_rtt.append(r.t - sent)
                self._on_flags(m["state_flags"], m, None)
            elif kind == "error":
                self.rx_errors += 1

    def _on_telemetry(self, t: float, m: dict[str, Any]) -> None:
        seq = m["pose_seq"]
        if self.first_counters is None:
            self.first_counters = dict(m["counters"])
        self.last_telemetry = m
        if m["state_flags"] & FLAGS["safety_report"]:
            if self.view is not None:
                self.view.telemetry(m, None, self.missing_replies)
            self._on_safety_report(m)
            return
        sent = self.tx_time.get(seq)
        if sent is not None:
            self.rtt.append(t - sent)
        if self.view is not None:
            self.view.telemetry(m, None if sent is None else t - sent, self.missing_replies)
        if self.running:
            self.arrivals.append(t)
        if seq in self.corrupted_seqs or seq in self.bad_pose_seqs:
            self.unexpected_used.append(seq)
        rec = self.replies.setdefault(seq, {"verdict": "unexpected"})
        rec["telemetry"] = m
        host_us = self.pose_time_us.get(seq, 0)
        self._on_flags(m["state_flags"], m, host_us)

    def _on_safety_report(self, m: dict[str, Any]) -> None:
        """A safety report (the board zeroed its command or disarmed on its own; it answers no
        pose): its ``applied`` goes to the plant, and it marks the blackout it falls in."""
        self.safety_reports.append(m)
        self.report_applied = list(m["applied"])
        flags = m["state_flags"]
        self._on_flags(flags, m, None)
        since = None if m["step_cost"] == REPORT_NO_VALID_POSE else m["step_cost"]
        self.event(
            "safety_report",
            ("disarmed" if not flags & FLAGS["armed"] else "zero command")
            + ("" if since is None else f", {since / 1000:.1f} ms after the last valid pose"),
        )
        if not self.running:
            return
        info = {
            "host_time_us": None, "board_time_us": m["board_time_us"], "seq": m["pose_seq"],
            "since_valid_us": since, "report": True,
        }
        started = [b for b in self.blackouts if b.start <= self.run_t]
        if not started:
            return
        b = max(started, key=lambda w: w.start)
        if b.last_valid is None or not b.armed_at_start:
            return
        if b.zero_command is None:
            b.zero_command = info
        if b.disarm is None and not flags & FLAGS["armed"]:
            b.disarm = info

    def _track_blackouts(self) -> Any:
        """The blackout window at the current run time (or None), noting when one begins or
        ends and whether the board was armed and running as it began."""
        w = self.injector.blackout_at(self.run_t)
        if w is self._blackout:
            return w
        if self._blackout is not None:
            self.event("blackout_end", f"t = {self.run_t:.3f} s")
        self._blackout = w
        if w is not None:
            tel = self.last_telemetry
            flags = 0 if tel is None else tel["state_flags"]
            armed = (
                self.board_disarmed_at is None and bool(flags & FLAGS["armed"])
                and bool(flags & FLAGS["running"])
            )
            for b in self.blackouts:
                if b.start == w.start and b.duration == w.duration and b.armed_at_start is None:
                    b.armed_at_start = armed
            self.event(
                "blackout_start",
                f"t = {self.run_t:.3f} s" + ("" if armed else " (board already disarmed)"),
            )
        return w

    def _on_flags(self, flags: int, m: dict[str, Any], host_us: int | None) -> None:
        self.board_emulated = bool(flags & FLAGS["emulator"])
        armed = bool(flags & FLAGS["armed"])
        if self.armed_by_host and not armed and not self.disarm_requested:
            if self.board_disarmed_at is None:
                self.board_disarmed_at = self.now()
                lost = bool(flags & FLAGS["link_lost_disarmed"])
                self.event(
                    "board_disarmed",
                    "the board disarmed itself after a link loss" if lost
                    else "the board disarmed itself",
                )
        if self.board_disarmed_at is not None and armed:
            for b in self.blackouts:
                if b.disarm is not None or b.armed_at_start is False:
                    b.rearmed_by_board = True
        if host_us is None or m["type"] != "telemetry":
            return
        running = bool(flags & FLAGS["running"])
        info = {"host_time_us": host_us, "board_time_us": m["board_time_us"], "seq": m["pose_seq"]}
        zero = bool(flags & FLAGS["zero_command"]) or not running
        valid_step = running and not zero and not (flags & FLAGS["occluded"])
        t_run = (host_us - self.run_start_us) * 1e-6 if self.running else -1.0
        for b in self.blackouts:
            if t_run < b.start:
                if valid_step:
                    b.last_valid = info
            elif b.last_valid is not None and b.armed_at_start:
                if b.zero_command is None and zero:
                    b.zero_command = info
                if b.disarm is None and not armed:
                    b.disarm = info

    def poll(self, timeout: float) -> None:
        """Receives for up to ``timeout`` s (returns at the first frames; with faults on what
        the board sends, at the first that survive them and are due)."""
        if not self.faults.receive_side:
            self.handle(self.link.poll(timeout))
            return
        inj = self.injector
        deadline = self.clock() + timeout
        while True:
            # Up to the deadline or the next delayed frame; the injector then hands out what
            # survives of the frames read and the delayed ones now due.
            now = self.clock()
            wait = deadline - now
            due = inj.next_release()
            if due is not None:
                wait = min(wait, due - now)
            got = inj.receive(self.link.poll(max(0.0, wait)), self.run_t, self.clock())
            if got:
                self.handle(got)
                return
            if self.clock() >= deadline:
                return

    # -- commands --------------------------------------------------------------------------

    def command(
        self, kind: str, body: dict[str, Any] | None = None, pump: Callable[[], None] | None = None
    ) -> dict[str, Any]:
        """Sends a command until acknowledged; returns the ack. ``BoardRefused`` when the board
        refuses it, ``LinkError`` when no ack comes."""
        self.cmd_seq = (self.cmd_seq + 1) % 65536
        msg = {"type": kind, "cmd_seq": self.cmd_seq, **(body or {})}
        self._log("tx", msg=msg)
        o = self.options
        for _attempt in range(o.ack_retries):
            # Signed anew for each try: the board refuses a counter it has seen.
            self._send_frame(self.link.sign(msg), kind)
            deadline = self.clock() + o.ack_timeout
            next_pump = self.clock()
            while self.clock() < deadline:
                if pump is not None and self.clock() >= next_pump:
                    pump()
                    next_pump += self.hold_interval
                wait = max(0.0, min(deadline, next_pump if pump else deadline) - self.clock())
                self.poll(wait)
                ack = self.acks.pop(self.cmd_seq, None)
                if ack is not None:
                    if not ack["accepted"]:
                        text = _native.ACK_REASON_TEXT.get(ack["reason"], ack["reason"])
                        raise BoardRefused(kind, text)
                    return ack
        raise LinkError(
            f"no acknowledgement of {kind} after {o.ack_retries} tries "
            f"({o.ack_timeout * 1e3:.0f} ms each) on {self.link.url}"
        )

    # -- status line ------------------------------------------------------------------------

    def _open_status(self) -> None:
        if not self.options.status:
            return
        from tqdm import tqdm

        self._status = tqdm(
            total=self.steps, unit="step", file=sys.stderr, dynamic_ncols=True, leave=True,
            desc=f"stream {self.source.name}",
        )

    def status(self, step: int, error: list[float] | None) -> None:
        """Updates the live status line (at most 5 times a second)."""
        if self._status is None:
            return
        now = self.clock()
        if now < self._status_next:
            return
        self._status_next = now + 0.2
        window = [t for t in self._sent_in_window if t > now - 1.0]
        self._sent_in_window = window
        rate = len(window)
        quality = 100.0 * (1.0 - self.missing_replies / max(1, self.expected_replies))
        rtt = np.median(self.rtt[-200:]) * 1e3 if self.rtt else float("nan")
        tel = self.last_telemetry
        crc = 0
        armed = "?"
        if tel is not None:
            base = self.first_counters or tel["counters"]
            crc = tel["counters"]["crc_errors"] - base["crc_errors"]
            armed = "ARMED" if tel["state_flags"] & FLAGS["armed"] else "disarmed"
        e_mm = (
            1e3 * math.hypot(error[0], error[1]) if error is not None else float("nan")
        )
        if not self.link.connected:
            armed += " LINK LOST"
        self._status.n = step
        self._status.set_postfix_str(
            f"{rate} poses/s, link {quality:.1f}%, rtt {rtt:.1f} ms, |e| {e_mm:.1f} mm, "
            f"crc {crc}, {armed}",
            refresh=True,
        )

    # -- phases ------------------------------------------------------------------------------

    def _keep_alive_pose(self) -> None:
        """A hold pose during the shutdown (phase ``shutdown``): the board, armed, would
        otherwise disarm itself 150 ms after the last pose, before the host's ``disarm``."""
        self._preroll_pose("shutdown")

    def _preroll_pose(self, phase: str = "preroll") -> None:
        # The pose's time first, then the pose: robot time advances by T_s per pose; a live
        # source's poses carry the host's monotonic clock.
        if self.virtual_time and isinstance(self.source, SimSource):
            self.pose_clock_us += round(self.ts * 1e6)
            msg = self._pose_message(None, list(self.source.world.pose))
        elif self.virtual_time:
            # A lockstep replay holds the log's first pose, one T_s of virtual time apart.
            assert isinstance(self.source, RealtimeSource)
            sample = self.source.preroll_sample()
            self.pose_clock_us += round(self.ts * 1e6)
            msg = self._pose_message(sample)
        else:
            assert isinstance(self.source, RealtimeSource)
            # One pose per hold interval: the samples in between are not sent.
            sample = self.source.preroll_sample()
            for _ in range(round(self.hold_interval / self.ts) - 1):
                sample = self.source.preroll_sample()
            self.pose_clock_us = max(self.pose_clock_us, round(self.clock() * 1e6))
            msg = self._pose_message(sample)
        self.send_pose(msg, phase)

    def open_session(self) -> None:
        """``hello`` until the board answers (see the module documentation)."""
        o = self.options
        msg = {"type": "hello", "host_nonce": self.host_nonce, "virtual_time": self.virtual_time}
        frame = self.link.sign(msg)
        self._log("tx", msg=msg)
        start = self.now()
        while self.session_reply is None:
            if self.now() - start > o.connect_timeout:
                raise LinkError(
                    f"the board does not answer on {self.link.url} (no session within "
                    f"{o.connect_timeout:g} s): is the firmware running, the baud rate right "
                    f"({self.link.baudrate}), the port the board's, its protocol version "
                    f"{_native.PROTOCOL_VERSION}?"
                )
            self._send_frame(frame, "hello")
            deadline = self.clock() + o.ack_timeout
            while self.session_reply is None and self.clock() < deadline:
                self.poll(max(0.0, deadline - self.clock()))
        reply = self.session_reply
        if reply["reason"] == "unauthenticated" or not reply.get("verified", True):
            raise LinkError(key_refusal(self.link.url, reply, self.link.auth.keyed))
        if not reply["accepted"]:
            text = _native.ACK_REASON_TEXT.get(reply["reason"], reply["reason"])
            raise LinkError(
                f"the board on {self.link.url} refused a new session ({text}): another host "
                "has it armed; wait until that host disarms it (or its link is lost for "
                "150 ms), then try again"
            )
        self.event(
            "session",
            f"host {self.host_nonce:016x}, board boot {reply['boot_nonce']:016x}",
        )

    def _on_session_reply(self, reply: dict[str, Any]) -> None:
        """The board's answer to our ``hello``: its tag checked with our key (an accepted one
        gives the session key that signs every later frame)."""
        verified = reply["reason"] != "unauthenticated" and bool(
            self.link.auth.accept_reply(reply)
        )
        if verified and reply["accepted"]:
            # The session's counters start at 1: the shadow's replay check with them.
            self.shadow.reset_replay()
        self.session_reply = {**reply, "verified": verified}

    def wait_healthy(self) -> None:
        """Pre-roll until the link has been healthy for ``healthy_s`` s."""
        o = self.options
        start = self.now()
        healthy_since: float | None = None
        missing_in_window = 0
        next_hb = 0.0
        while True:
            now = self.now()
            if now - start > o.connect_timeout:
                raise LinkError(
                    f"the board does not answer on {self.link.url} (no healthy link within "
                    f"{o.connect_timeout:g} s): is the firmware running, the baud rate right "
                    f"({self.link.baudrate}), the port the board's?"
                )
            if now >= next_hb:
                self.send_heartbeat()
                next_hb = now + o.heartbeat_interval
            self._preroll_pose()
            deadline = self.clock() + (o.reply_timeout if self.lockstep else self.ts)
            got = False
            while self.clock() < deadline:
                self.poll(max(0.0, deadline - self.clock()))
                if "telemetry" in self.replies.get(self.seq, {}):
                    got = True
                    if self.lockstep:
                        break
            if not self.lockstep:
                # A board still configured by an earlier session answers every n-th pose
                # only (its telemetry_divider), a slow link late: an answer to any pose sent
                # within the window counts.
                got = self._answered_since(self.clock() - PREROLL_ANSWER_WINDOW_S)
            bad = self.rx_errors > 0 or not self.link.connected
            if got and not bad:
                if healthy_since is None:
                    healthy_since = self.now()
                    missing_in_window = 0
            else:
                missing_in_window += 1
                if bad or missing_in_window > 1:
                    healthy_since = None
                    self.rx_errors = 0
            if healthy_since is not None and self.now() - healthy_since >= o.healthy_s:
                if self.hb_rtt:
                    self.event("link_healthy", f"{o.healthy_s:g} s of answered poses")
                    return
            if self.lockstep:
                # The emulator's clock follows the pose timestamps; keep the wall pace gentle.
                time.sleep(0.0005)

    def _answered_since(self, since: float) -> bool:
        """A pose sent at or after ``since`` (host monotonic s) has its telemetry."""
        seq = self.seq
        while seq > 0:
            sent = self.tx_time.get(seq)
            if sent is None or sent < since:
                return False
            if "telemetry" in self.replies.get(seq, {}):
                return True
            seq -= 1
        return False

    def setup(self) -> None:
        """Configure, arm, start."""
        wire = board_setup(self.scenario, self.options)
        config = wire["config"]
        self.config_msg = {"config": config}
        self.command("set_config", self.config_msg, pump=self._preroll_pose)
        self.event(
            "configured",
            f"tau = {config['delay_samples']} samples, p = {config['extended_states']}",
        )
        # From here on every exit path disarms, even before the ack (Ctrl-C while arming).
        self.arm_sent = True
        self.command("arm", pump=self._preroll_pose)
        self.gate.reset()
        self.armed_by_host = True
        self.event("armed")
        start = {
            "start_time_us": 0,
            "trajectory": wire["trajectory"],
            "initial_estimate": wire["initial_estimate"],
        }
        self.start_msg = start
        # No pose may reach the board between start and the first trajectory pose in
        # lockstep (it would become step 0); live sources keep the link alive instead.
        self.command("start_trajectory", start, pump=None if self.lockstep else self._preroll_pose)
        self.event("started", start["trajectory"]["kind"])

    def _wait_reply(self, seq: int, timeout: float) -> dict[str, Any] | None:
        deadline = self.clock() + timeout
        while True:
            rec = self.replies.get(seq)
            if rec is not None and "telemetry" in rec:
                return rec["telemetry"]
            left = deadline - self.clock()
            if left <= 0:
                return None
            self.poll(left)

    def run_lockstep(self) -> None:
        """The trajectory with the simulated robot, one step per answered pose."""
        assert isinstance(self.source, SimSource)
        world = self.source.world
        applied = [0.0, 0.0, 0.0]
        self.run_start_us = self.pose_clock_us + round(self.ts * 1e6)
        self.running = True
        self.injector.enabled = True
        # During a blackout: the wall time of its first step and that step's index.
        blackout_wall: float | None = None
        blackout_k0 = 0
        steps = min(self.steps, int(world.steps))
        for k in range(steps):
            self.run_t = k * self.ts
            b = self._track_blackouts()
            if b is None:
                blackout_wall = None
            elif blackout_wall is None:
                blackout_wall, blackout_k0 = self.clock(), k
                self._blackout_clock_us = self.pose_clock_us
            self.pose_clock_us = self.run_start_us + round(k * self.ts * 1e6)
            measured = world.measure()
            sample = (
                Sample(self.now(), *measured, True) if measured is not None
                else Sample.occluded(self.now())
            )
            msg = self._pose_message(sample)
            self.send_pose(msg, "run")
            telemetry = None
            if msg["seq"] in self.replies:
                telemetry = self._wait_reply(msg["seq"], self.options.lockstep_reply_timeout)
                if telemetry is None:
                    self.missing_replies += 1
                    self.event("missing_reply", f"no telemetry for pose {msg['seq']}")
            elif blackout_wall is not None:
                # The board hears no pose: its clock moves on by time-only frames (the
                # emulator's) or by itself (a real board's, then in wall time), and the plant
                # gets what the board reports applying (its safety reports).
                self.report_applied = None
                self.advance_board_clock(self.pose_clock_us)
                if not self.board_emulated:
                    end = blackout_wall + (k - blackout_k0 + 1) * self.ts
                    while self.clock() < end:
                        self.poll(max(0.0, end - self.clock()))
                if self.report_applied is not None:
                    applied = self.report_applied
            else:
                self.report_applied = None
                self.poll(0.0)
                if self.report_applied is not None:
                    applied = self.report_applied
            if telemetry is not None:
                applied = list(telemetry["applied"])
                # the board's controller output, for the effort and delay-estimate metrics
                world.record_controller_output(telemetry["command"], telemetry["delay_estimate"])
            pose = list(world.pose)
            ok = world.advance(applied)
            self._record(
                k, pose, list(world.reference), list(world.error), applied, measured, telemetry
            )
            self.status(k + 1, list(world.error))
            if not ok:
                self.event("diverged", f"t = {self.run_t:.3f} s")
                break
        self._end_faults()

    def _record(
        self, k: int, pose: list[float], reference: list[float], error: list[float],
        applied: list[float], measured: Any, telemetry: dict[str, Any] | None,
    ) -> None:
        zero = [math.nan] * 3
        s = self.series
        s["t"].append(k * self.ts)
        s["pose"].append(pose)
        s["reference"].append(reference)
        s["error"].append(error)
        s["applied"].append(applied)
        s["measured"].append(list(measured) if measured is not None else zero)
        for key, name in (
            ("command", "command"), ("command_unsaturated", "command_unsaturated"),
            ("estimate", "estimate"), ("predicted_disturbance", "predicted_disturbance"),
        ):
            s[key].append(list(telemetry[name]) if telemetry is not None else zero)
        for key in ("delay_estimate", "delay_confidence"):
            s[key].append(float(telemetry[key]) if telemetry is not None else math.nan)
        self._log(
            "sim", k=k, time=k * self.ts, pose=pose, reference=reference, error=error,
            applied=applied, measured=None if measured is None else list(measured),
        )
        if self.view is not None:
            self.view.step(k, pose, reference, error)

    def run_realtime(self) -> None:
        """The trajectory with a live source, at the source's rate."""
        assert isinstance(self.source, RealtimeSource)
        self.running = True
        self.injector.enabled = True
        t_start = self.now()
        if self.virtual_time:
            # The log's times from one T_s after the pre-roll's last pose.
            self.run_start_us = self.pose_clock_us + round(self.ts * 1e6)
        else:
            self.run_start_us = round(self.clock() * 1e6)
        k = 0
        reference = _reference_of(self.scenario)
        while True:
            self.run_t = self.now() - t_start
            if self._track_blackouts() is not None:
                # the host's time goes on for an emulated board (see the module documentation)
                self.send_heartbeat(time_only=True)
            paced = getattr(self.source, "lockstep", False)
            if not paced and self.run_t >= self.duration:
                break
            try:
                sample = self.source.next_sample()
            except StopIteration:
                self.event("source_ended", f"after {k} samples")
                break
            if self.virtual_time:
                # never behind the last pose's time (a log's times only go forward)
                self.pose_clock_us = max(
                    self.pose_clock_us + 1, self.run_start_us + round(sample.t * 1e6)
                )
            else:
                self.pose_clock_us = round(sample.t * 1e6)
            msg = self._pose_message(sample)
            self.send_pose(msg, "run")
            if getattr(self.source, "lockstep", False):
                if msg["seq"] in self.replies and self._wait_reply(
                    msg["seq"], self.options.lockstep_reply_timeout
                ) is None:
                    self.missing_replies += 1
            self.poll(0.0)
            if not self.link.connected and self.link.lost_for > self.options.reconnect_timeout:
                raise LinkError(
                    f"{self.link.url} lost for {self.link.lost_for:.1f} s and not back"
                )
            k += 1
            error = None
            tel = self.last_telemetry
            if tel is not None and reference is not None and sample.valid:
                ref, _ = reference.sample(tel["step"] * self.ts)
                error = [sample.x - ref[0], sample.y - ref[1]]
            self.status(min(k, self.steps), error)
        self._end_faults()

    def _end_faults(self) -> None:
        held = self.injector.flush()
        if held:
            for m in self.shadow.feed(held):
                self._expect(m)
            self.link.write(held)
        self.injector.enabled = False
        self.run_t = self.duration
        # Stop at once (the board must not run on without poses), then collect the last
        # answers while hold poses keep the link alive (no control step runs any more).
        self._stop_if_running()
        # 0.1 s at least; in lockstep, until every pose the board owes an answer has it (a
        # reordered frame flushed just now may be answered last), within the lockstep timeout.
        start = self.clock()
        owed_up_to = self.seq
        end = start + 0.1
        last = start + (self.options.lockstep_reply_timeout if self.lockstep else 0.1)
        next_pose = self.clock()
        while self.clock() < end or (self.clock() < last and self._replies_owed(owed_up_to)):
            if self.clock() >= next_pose:
                self._keep_alive_pose()
                next_pose += self.hold_interval
            self.poll(max(0.0, min(max(end, self.clock() + 0.01), next_pose) - self.clock()))
        self.run_counters = dict(self.last_telemetry["counters"]) if self.last_telemetry else None

    def _replies_owed(self, up_to: int) -> bool:
        """A pose up to ``up_to`` that the board's gate accepts (as the shadow gate says) is
        still unanswered."""
        return any(
            "telemetry" not in r for seq, r in self.replies.items()
            if seq <= up_to and r["verdict"] in ("measured", "occluded")
        )

    def _stop_if_running(self) -> None:
        """``stop``, acknowledged, when the board's last telemetry says it runs."""
        tel = self.last_telemetry
        if tel is not None and tel["state_flags"] & FLAGS["running"]:
            try:
                # A live session keeps the link alive while the ack comes (a Bluetooth round
                # trip is longer than the board's 48 ms of link silence); in lockstep a pose
                # would be a step, and the emulator's time waits for the host.
                self.command("stop", pump=None if self.lockstep else self._keep_alive_pose)
                self.event("stopped")
            except BoardRefused as exc:
                self.event("stop_refused", exc.reason)

    def shutdown(self) -> None:
        """Stop and disarm, each acknowledged (best effort after a link error). Hold poses
        keep the link alive once stopped, so that the board is disarmed by the host, not by
        its link-loss rule."""
        try:
            self.injector.enabled = False
            self.disarm_requested = True
            self._stop_if_running()
            self.command("disarm", pump=self._keep_alive_pose)
            self.event("disarmed")
        except LinkError as exc:
            self.event("shutdown_failed", str(exc))
            raise
        except KeyboardInterrupt:
            # A second Ctrl-C (or a signal) during the orderly stop: stop and disarm at once,
            # unacknowledged, and leave.
            self.stop_and_disarm_now()
            self.event("shutdown_interrupted", "stop and disarm sent, not acknowledged")
            raise

    def stop_and_disarm_now(self) -> None:
        """Sends ``stop`` and ``disarm`` once each, straight to the link (past the fault
        injector), without waiting for their acknowledgements: the exit path of a second
        Ctrl-C. The board disarms on the frame; were it lost, its 150 ms rule does."""
        for kind in ("stop", "disarm"):
            self.cmd_seq = (self.cmd_seq + 1) % 65536
            msg = {"type": kind, "cmd_seq": self.cmd_seq}
            frame = self.link.sign(msg)
            for m in self.shadow.feed(frame):
                self._expect(m)
            self.frames_sent += 1
            self.link.write(frame)
            self._log("tx", msg=msg)

    def _await_acks(self, timeout: float) -> None:
        """Receives until every acknowledgement owed has arrived (late ones after a retry
        included) and, in lockstep (where the board answers every accepted pose), the answer
        to the last pose sent, or ``timeout`` s passed; no command waits for them any more."""
        deadline = self.clock() + timeout

        def owed() -> bool:
            if any(self.acks_received.get(k, 0) < n for k, n in self.acks_owed.items()):
                return True
            if not self.lockstep:
                return False
            last = max((k for k, r in self.replies.items()
                        if r["verdict"] in ("measured", "occluded")), default=None)
            return last is not None and "telemetry" not in self.replies[last]

        while self.clock() < deadline and owed():
            self.poll(max(0.0, deadline - self.clock()))

    # -- the whole session -----------------------------------------------------------------

    def run(self) -> SessionResult:
        """Runs the whole session; returns its result (also logged as the summary).

        The objects that exist when it starts are frozen for its duration (``gc.freeze``; see
        the module's header, "Garbage collection"), and unfrozen at its end unless the caller
        had frozen some already (``gc.get_freeze_count() > 0``; those stay as they were)."""
        frozen_by_caller = gc.get_freeze_count() > 0
        gc.freeze()
        try:
            return self._run()
        finally:
            if not frozen_by_caller:
                gc.unfreeze()

    def _run(self) -> SessionResult:
        if self.log is not None:
            self.log.header(
                port=self.link.url, source=self.source.name, scenario=self.scenario,
                faults=self.faults.to_dict(), lockstep=self.lockstep, duration=self.duration,
            )
        interrupted = False
        self._open_status()
        try:
            try:
                self.open_session()
                self.wait_healthy()
                self.setup()
                if self.log is not None:
                    self.log.write(
                        "header_extra", self.now(), config=self.config_msg,
                        trajectory=self.start_msg,
                    )
                if self.lockstep and isinstance(self.source, SimSource):
                    self.run_lockstep()
                else:
                    self.run_realtime()
            except KeyboardInterrupt as exc:
                interrupted = True
                self.interruption = exc
                self.event("interrupted", str(exc) or "Ctrl-C")
            finally:
                if self.armed_by_host or self.arm_sent:
                    self.shutdown()
                    self._await_acks(1.0)
        finally:
            if self._status is not None:
                self._status.close()
                self._status = None
        result = self.result(interrupted)
        self._log("summary", **{k: v for k, v in result.__dict__.items() if k != "run"})
        if self.log is not None:
            self.log.flush()
        return result

    # -- results -----------------------------------------------------------------------------

    def result(self, interrupted: bool) -> SessionResult:
        """Metrics, link and safety figures of the session."""
        metrics = self._metrics()
        first = self.first_counters or {}
        last = self.run_counters or (self.last_telemetry or {}).get("counters") or {}

        def delta(key: str) -> int:
            return int(last.get(key, 0) - first.get(key, 0))

        shadow = self.shadow.counters
        c = self.injector.counters
        link = {
            "sent": self.run_frames_sent,
            "corrupted": c.corrupted,
            "rejected": delta("crc_errors") + delta("decode_errors"),
            # a duplicated or reordered frame is refused by the counter check of the link
            # authentication (a replay); a pose older than the gate's last, as stale
            "duplicates_refused": delta("stale_poses") + delta("unauthenticated_frames"),
            "rejected_poses": delta("rejected_poses"),
            "expected_duplicates_refused": self.expected_refusals["stale"]
            + shadow["unauthenticated"],
            "unauthenticated": delta("unauthenticated_frames"),
            "expected_unauthenticated": shadow["unauthenticated"],
            "expected_rejected_poses": self.expected_refusals["rejected"],
            "expected_rejected": shadow["crc_errors"] + shadow["decode_errors"],
            "bad_poses_sent": c.bad_poses,
            "duplicates_sent": c.duplicated,
            "reordered": c.reordered,
            "dropped": c.dropped,
            "blackout_frames": c.blackout_frames,
            "corrupted_used": sorted(set(self.unexpected_used)),
            "missing_replies": self.missing_replies,
            # the board's count of frames its transmit ring dropped (whole frames)
            "tx_dropped": int(last["tx_dropped"] - first["tx_dropped"]) if last and first else 0,
            "acks_lost": sum(
                max(0, n - self.acks_received.get(k, 0)) for k, n in self.acks_owed.items()
            ),
            "telemetry_divider": self.options.telemetry_divider,
            "rx_errors": self.link.stats.errors,
            "reconnects": self.link.stats.reconnects,
            "session": None if self.session_reply is None else {
                "host_nonce": self.host_nonce,
                "boot_nonce": self.session_reply["boot_nonce"],
            },
            "faults": c.to_dict(),
        }
        host_clock = bool(
            self.last_telemetry is not None
            and self.last_telemetry["state_flags"] & FLAGS["emulator"]
        )
        safety = {
            "blackouts": [b.result(host_clock) for b in self.blackouts],
            "board_disarmed_at_s": self.board_disarmed_at,
        }
        arrivals = np.diff(np.asarray(self.arrivals)) if len(self.arrivals) > 1 else []
        timing = {
            "inter_arrival_ms": percentile_summary(arrivals),
            "rtt_ms": percentile_summary(self.rtt),
            "heartbeat_rtt_ms": percentile_summary(self.hb_rtt),
        }
        counts = {
            "poses_sent": self.poses_sent,
            "frames_sent": self.frames_sent,
            "expected_replies": self.expected_replies,
            "bytes_sent": self.link.stats.bytes_sent,
            "bytes_received": self.link.stats.bytes_received,
            "source_skipped": int(getattr(self.source, "skipped", 0)),
        }
        run = {k: np.asarray(v, dtype=float) for k, v in self.series.items()}
        # The board reports its disturbance estimate as the prediction F̂(t + τ).
        run["disturbance_estimate"] = run["predicted_disturbance"]
        return SessionResult(
            metrics=metrics, link=link, safety=safety, timing=timing, counts=counts,
            events=self.events, interrupted=interrupted, run=run,
        )

    def _metrics(self) -> dict[str, Any]:
        if isinstance(self.source, SimSource):
            return dict(self.source.world.metrics())
        return realtime_metrics(
            self.replies, self.pose_time_us, self.scenario, self.ts, start=self._blend_start()
        )

    def _blend_start(self) -> tuple[list[float], float] | None:
        """The pose the board's reference started from and its time (s): the pose of the
        first running step that had a measurement (the core's ``StartBlend`` begins there)."""
        steps = sorted(
            (r["telemetry"]["step"], r["telemetry"]["pose_seq"]) for r in self.replies.values()
            if "telemetry" in r and r["telemetry"]["state_flags"] & FLAGS["running"]
            and not r["telemetry"]["state_flags"] & FLAGS["occluded"]
        )
        for step, seq in steps:
            if seq in self.sent_poses and seq not in self.bad_pose_seqs:
                return self.sent_poses[seq], step * self.ts
        return None


def key_refusal(url: str, reply: dict[str, Any], keyed: bool) -> str:
    """The one-line error when the board and the host do not share a key."""
    board_keyed = bool(reply["state_flags"] & FLAGS["keyed"])
    if not keyed and board_keyed:
        return (
            f"the board on {url} has a link key and refused our frames: pass --key FILE "
            "(the key file it was flashed with; docs/security.md)"
        )
    if keyed and not board_keyed:
        return (
            f"the board on {url} has no link key, and ours does not match it: flash the key "
            "into the board (docs/security.md), or run without --key"
        )
    return (
        f"the board on {url} refused our key (wrong key file: the board holds another key; "
        "docs/security.md)"
    )


def _reference_of(scenario: dict[str, Any]) -> Any:
    """The core reference the board runs for ``scenario`` (the simulator's mapping)."""
    return _native.Reference.of_scenario(scenario)


def realtime_metrics(
    replies: dict[int, dict[str, Any]], pose_time_us: dict[int, int], scenario: dict[str, Any],
    ts: float, start: tuple[list[float], float] | None = None,
) -> dict[str, Any]:
    """Metrics of a live run: the board's estimate ξ̂ against the reference ξ*(k·T_s) of each
    running step (the true pose is unknown on the host). Same keys as ``simulate``. With a
    blended start (``[start] reference = "blend"``), ``start`` = (the first measured pose the
    board used, its time in s) places the blend as the board's controller did."""
    rows = [
        r["telemetry"] for r in replies.values()
        if "telemetry" in r and r["telemetry"]["state_flags"] & FLAGS["running"]
    ]
    rows.sort(key=lambda m: m["step"])
    nan_axes = {"x": math.nan, "y": math.nan, "psi": math.nan}
    if not rows:
        return {
            "rmse": nan_axes, "iae": nan_axes, "peak": nan_axes, "rmse_steady": nan_axes,
            "diverged": False, "divergence_time": None, "horizon_s": 0.0, "steps": 0,
        }
    t = np.array([m["step"] * ts for m in rows])
    est = np.array([m["estimate"] for m in rows], dtype=float)
    if start is None:
        ref, _ = _native.scenario_reference_samples(scenario, t)
    else:
        ref, _ = _native.scenario_reference_samples(scenario, t, start[0], start[1])
    err = est - np.asarray(ref)
    err[:, 2] = np.asarray(_native.wrap_angle(err[:, 2]), dtype=float)
    half = len(t) // 2

    def block(e: np.ndarray) -> tuple[dict[str, float], ...]:
        if len(e) == 0:
            return (nan_axes, nan_axes, nan_axes)
        m = _native.tracking_metrics(e, ts)  # the core's TrackingMetrics
        return (m["rmse"], m["iae"], m["peak"])

    rmse, iae, peak = block(err)
    rmse_s, iae_s, peak_s = block(err[half:])
    # The effort of the board's commands over the steps it answered (the core's rule; a step
    # without telemetry breaks the series, so with a telemetry divider above 1 there is no
    # pair and the effort is None; a step answered twice counts once).
    steps, first = np.unique(np.array([m["step"] for m in rows], dtype=np.int64),
                             return_index=True)
    commands = np.array([rows[i]["command"] for i in first], dtype=float)
    effort = _native.command_effort(steps, commands, ts, int(rows[half]["step"]))
    return {
        "rmse": rmse, "iae": iae, "peak": peak, "rmse_steady": rmse_s, "iae_steady": iae_s,
        "peak_steady": peak_s, "diverged": False, "divergence_time": None,
        "horizon_s": float(len(t) * ts), "steps": len(t), "error_of": "board estimate",
        "effort": effort["effort"], "effort_steady": effort["effort_steady"],
    }
