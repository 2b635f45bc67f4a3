"""A view of a run in Rerun (the optional extra ``omniadrc[viz]``, package ``rerun-sdk``).

``omniadrc simulate ... --view`` and ``omniadrc stream ... --view`` spawn the Rerun viewer and
stream the recording to it; ``--rrd FILE`` saves the same recording to FILE instead (both
options together do both). Without the extra, either option is one error line naming the
install command (:data:`INSTALL`), exit status 2.

The recording (application id ``omniadrc``):

* **Timelines.** ``time``: the run's time, seconds (``k·T_s``: simulation time, or the
  board's step × T_s in a stream); ``step``: the step index k. Session events also carry
  ``session_time`` (seconds since the host started the session).
* **The plane** (``/plane``, metres, world frame, z up; a 3D view looking down, since Rerun's
  2D view draws y downwards): ``reference_path`` (the whole reference curve, static),
  ``reference`` (ξ*(t)), ``robot`` (a flat disc of the base radius at the true pose in
  simulation and in a lockstep ``stream --source sim``, at the measured pose the board was
  sent otherwise) with ``robot/heading`` (an arrow along ψ, length the base radius),
  ``trail`` (the robot's positions, shown from the start up to the time cursor), ``estimate``
  (the observer's ξ̂, the board's in a stream) and ``measured`` (the measured pose the
  controller saw; NaN while occluded). Their small heights over z = 0 only set the drawing
  order.
* **Time series** (``/series``): ``error/{x,y,psi}`` (tracking error ξ − ξ*, m and rad; in a
  live stream the board's estimate minus the reference, the true pose being unknown),
  ``command/{vx,vy,w}/{unsaturated,saturated,applied}`` (body frame, m/s and rad/s: the
  controller's command before and after the limits, and the one the plant got after the
  delay), ``disturbance/{x,y,psi}/predicted`` (F̂(t + τ)) and, in simulation,
  ``disturbance/{x,y,psi}/true`` (F(t)), ``delay/estimate`` (s) and ``delay/confidence``
  (0..1) when the run carries a delay estimate (``delay_estimate``/``delay_confidence`` in the
  simulation result or the telemetry), and in a stream the link health ``link/rtt_ms`` (pose →
  telemetry round trip), ``link/rejected`` (frames the board's decoder refused: CRC and
  decode errors), ``link/duplicates_refused``, ``link/rejected_poses``, ``link/tx_dropped``
  (board counters, counted from the session's first telemetry) and ``link/missing_replies``.
* **Events** (``/events``, text log): the session's events (``armed``, ``blackout_start``,
  ``safety_report``, ``board_disarmed``, ...), safety events at level ``WARN``.

A stream logs as telemetry arrives, buffered and sent in columns about ten times a second, so
the control link pays a few list appends per step. A logging error is reported once on
stderr and turns the view off; the session goes on.
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

#: The command that installs the extra.
INSTALL = "pip install 'omniadrc[viz]'"
APPLICATION_ID = "omniadrc"
TIMELINE = "time"
STEP_TIMELINE = "step"
#: Seconds of wall time between two sends of a live recording's buffered rows.
FLUSH_INTERVAL = 0.1

AXES = ("x", "y", "psi")
COMMAND_AXES = ("vx", "vy", "w")
COMMAND_KINDS = (
    ("unsaturated", "command_unsaturated"), ("saturated", "command"), ("applied", "applied"),
)
#: Keys of a per-step delay estimate (s) and its confidence (0..1), in a simulation result
#: and in a telemetry message alike.
DELAY_KEYS = (("estimate", "delay_estimate"), ("confidence", "delay_confidence"))
#: Board counters shown as link health: entity name → counter keys summed.
LINK_COUNTERS = (
    ("rejected", ("crc_errors", "decode_errors")),
    ("duplicates_refused", ("stale_poses",)),
    ("rejected_poses", ("rejected_poses",)),
    ("tx_dropped", ("tx_dropped",)),
)
#: Session events logged at level WARN.
SAFETY_EVENTS = frozenset({
    "safety_report", "board_disarmed", "blackout_start", "blackout_end", "missing_reply",
    "diverged", "link_lost", "shutdown_failed", "shutdown_interrupted", "interrupted",
    "stop_refused",
})

_COLORS = {
    "robot": (31, 119, 180), "reference": (214, 39, 40), "estimate": (44, 160, 44),
    "measured": (150, 150, 150), "trail": (120, 170, 220),
    "unsaturated": (255, 127, 14), "saturated": (31, 119, 180), "applied": (44, 160, 44),
    "predicted": (31, 119, 180), "true": (214, 39, 40),
    "x": (214, 39, 40), "y": (44, 160, 44), "psi": (31, 119, 180),
}


class MissingExtra(ValueError):
    """``--view``/``--rrd`` without the Rerun SDK installed (a ``ValueError``: the command
    line reports it as one line, exit status 2)."""


def import_rerun() -> Any:
    """The ``rerun`` module, or :class:`MissingExtra` naming the install command."""
    try:
        import rerun
        import rerun.blueprint  # noqa: F401
    except ImportError:
        raise MissingExtra(
            f"--view and --rrd need the Rerun SDK (rerun-sdk), which is not installed: "
            f"{INSTALL}"
        ) from None
    return rerun


def check(args: Any) -> None:
    """Fails early (before the run) when ``--view``/``--rrd`` cannot work here:
    :class:`MissingExtra` without the SDK; for ``--view`` on Linux without a display
    (``DISPLAY``/``WAYLAND_DISPLAY`` unset), a ``ValueError`` pointing at ``--rrd``."""
    if not wanted(args):
        return
    import_rerun()
    if getattr(args, "view", False) and display_missing():
        raise ValueError(
            "--view: no display here (DISPLAY and WAYLAND_DISPLAY are unset), the viewer "
            "cannot open; save the recording with --rrd FILE and open it with `rerun FILE` "
            "where there is one"
        )


def display_missing() -> bool:
    """Linux without an X11 or Wayland display (the viewer is a desktop window)."""
    if not sys.platform.startswith("linux"):
        return False
    return not any(os.environ.get(v) for v in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"))


def viewer_executable() -> str | None:
    """The ``rerun`` viewer installed with the SDK (package ``rerun_cli``), else ``None``
    (the SDK then looks on ``PATH``)."""
    try:
        import rerun_cli
    except ImportError:
        return None
    exe = Path(rerun_cli.__file__).parent / ("rerun.exe" if sys.platform == "win32" else "rerun")
    return str(exe) if exe.is_file() else None


def add_arguments(parser: Any) -> None:
    """``--view`` and ``--rrd FILE`` (for ``simulate`` and ``stream``)."""
    parser.add_argument(
        "--view", action="store_true",
        help=f"show the run live in the Rerun viewer (needs the viz extra: {INSTALL})",
    )
    parser.add_argument(
        "--rrd", metavar="FILE.rrd", default=None,
        help="save the Rerun recording to FILE instead of spawning the viewer (with --view: "
        "both)",
    )


def wanted(args: Any) -> bool:
    """Whether ``--view`` or ``--rrd`` was given."""
    return bool(getattr(args, "view", False) or getattr(args, "rrd", None))


def blueprint(
    rrb: Any, *, stream: bool, path: np.ndarray | None = None, delay: bool = True,
) -> Any:
    """The layout: the plane on the left, seen from above (x right, y up: Rerun's 2D view
    draws y down, so the plane is a 3D view with its camera over the reference ``path``);
    errors, commands, disturbance, delay (unless ``delay`` is false: a run known to carry no
    delay estimate), and the link and the events for a stream, on the right."""
    trail = rrb.VisibleTimeRange(
        TIMELINE, start=rrb.TimeRangeBoundary.infinite(),
        end=rrb.TimeRangeBoundary.cursor_relative(),
    )
    eye = None
    if path is not None and len(path) and np.all(np.isfinite(path[:, :2])):
        lo, hi = path[:, :2].min(axis=0), path[:, :2].max(axis=0)
        cx, cy = (lo + hi) / 2
        height = 1.6 * max(float(np.max(hi - lo)), 0.5) + 0.5
        eye = rrb.EyeControls3D(
            kind=rrb.Eye3DKind.Orbital, position=[cx, cy, height], look_target=[cx, cy, 0.0],
            eye_up=[0.0, 1.0, 0.0],
        )
    plane = rrb.Spatial3DView(
        origin="/plane", name="plane (m, seen from above)", overrides={"/plane/trail": trail},
        eye_controls=eye, line_grid=rrb.LineGrid3D(visible=True, spacing=0.1),
    )

    def tabs(kind: str, axes: tuple[str, ...], unit: str, title: str) -> Any:
        return rrb.Tabs(*[
            rrb.TimeSeriesView(origin=f"/series/{kind}/{a}", name=f"{title} {a} ({u})")
            for a, u in zip(axes, unit.split(","), strict=True)
        ])

    link = rrb.Tabs(
        rrb.TimeSeriesView(origin="/series/link/rtt_ms", name="round trip (ms)"),
        rrb.TimeSeriesView(
            origin="/series/link", name="link counters",
            contents=["+ $origin/**", "- /series/link/rtt_ms"],
        ),
    )
    right = [
        rrb.TimeSeriesView(origin="/series/error", name="tracking error (m, rad)"),
        tabs("command", COMMAND_AXES, "m/s,m/s,rad/s", "command"),
        tabs("disturbance", AXES, "m/s,m/s,rad/s", "disturbance"),
    ]
    if delay:
        right.append(
            rrb.TimeSeriesView(origin="/series/delay", name="delay estimate (s) and confidence"))
    if stream:
        right.append(rrb.Horizontal(link, rrb.TextLogView(origin="/events", name="events")))
    return rrb.Blueprint(
        rrb.Horizontal(plane, rrb.Vertical(*right), column_shares=[2, 3]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="expanded"),
    )


class Recording:
    """A Rerun recording stream with this project's entities (see the module documentation).

    ``view``: spawn the viewer and stream to it; ``rrd``: save to this file. ``name`` is the
    recording's name in the viewer; ``path``: the whole reference curve (``(n, 3)`` poses,
    drawn static, and where the camera looks); ``base_radius`` the robot's radius, m;
    ``delay``: the layout has the delay estimate's plot."""

    def __init__(
        self, name: str, *, view: bool, rrd: str | None, stream: bool,
        path: np.ndarray | None = None, base_radius: float = 0.15, delay: bool = True,
    ) -> None:
        rr = import_rerun()
        self.rr = rr
        self.base_radius = float(base_radius)
        self.rec = rr.RecordingStream(APPLICATION_ID)
        path = None if path is None else np.asarray(path, dtype=float)
        bp = blueprint(rr.blueprint, stream=stream, path=path, delay=delay)
        if rrd:
            Path(rrd).parent.mkdir(parents=True, exist_ok=True)
        if view:
            self._spawn(bp, connect=not rrd)
        if view and rrd:
            self.rec.set_sinks(rr.GrpcSink(), rr.FileSink(str(rrd)), default_blueprint=bp)
        elif rrd:
            self.rec.save(str(rrd), default_blueprint=bp)
        self.rec.send_recording_name(name)
        self._styles()
        if path is not None:
            self._reference_path(path)

    def _spawn(self, bp: Any, connect: bool) -> None:
        """Starts the viewer (the one that came with the SDK, found even when the venv's
        ``bin`` is not on ``PATH``); ``OSError`` in one line when it cannot start."""
        try:
            self.rr.spawn(
                connect=connect, executable_path=viewer_executable(), recording=self.rec,
                default_blueprint=bp if connect else None,
            )
        except RuntimeError as exc:
            first = next((line.strip() for line in str(exc).splitlines() if line.strip()), "")
            raise OSError(f"--view: the Rerun viewer did not start: {first}") from None

    def _styles(self) -> None:
        """Static colours, sizes and series names."""
        rr, log = self.rr, self.rec.log
        r = self.base_radius
        log("plane", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        # the robot a translucent disc of its base radius on the plane, the points above it
        log("plane/robot", rr.Cylinders3D.from_fields(
            lengths=[0.004], radii=[r], colors=[(*_COLORS["robot"], 110)]), static=True)
        log("plane/robot/heading", rr.Arrows3D.from_fields(
            colors=[_COLORS["robot"]], radii=[0.006]), static=True)
        log("plane/trail", rr.Points3D.from_fields(
            colors=[_COLORS["trail"]], radii=[0.003]), static=True)
        for name, radius in (("reference", 0.025), ("measured", 0.008), ("estimate", 0.02)):
            log(f"plane/{name}", rr.Points3D.from_fields(
                colors=[_COLORS[name]], radii=[radius]), static=True)
        for a in COMMAND_AXES:
            for kind, _ in COMMAND_KINDS:
                log(f"series/command/{a}/{kind}",
                    rr.SeriesLines(names=kind, colors=[_COLORS[kind]]), static=True)
        for a in AXES:
            log(f"series/error/{a}", rr.SeriesLines(names=f"e_{a}", colors=[_COLORS[a]]),
                static=True)
            for kind, label in (("predicted", "F̂(t+τ)"), ("true", "F(t)")):
                log(f"series/disturbance/{a}/{kind}",
                    rr.SeriesLines(names=label, colors=[_COLORS[kind]]), static=True)

    def _reference_path(self, points: np.ndarray) -> None:
        """The whole reference curve, static, on the plane."""
        self.rec.log(
            "plane/reference_path",
            self.rr.LineStrips3D(
                [_on_plane(points, "plane/reference_path")], colors=[_COLORS["reference"]],
                radii=[0.003]),
            static=True,
        )

    def send(self, t: np.ndarray, step: np.ndarray, rows: Mapping[str, Any]) -> None:
        """Sends columns: ``rows`` maps an entity path to its values, one per time in ``t``
        (seconds) and ``step``: ``(n,)`` scalars for ``series/...``, ``(n, 3)`` poses for the
        plane's points (``plane/robot`` also draws ``plane/robot/heading`` and
        ``plane/trail``)."""
        rr = self.rr
        indexes = [
            rr.TimeColumn(TIMELINE, duration=np.asarray(t, dtype=float)),
            rr.TimeColumn(STEP_TIMELINE, sequence=np.asarray(step, dtype=np.int64)),
        ]
        for entity, values in rows.items():
            v = np.asarray(values, dtype=float)
            if entity.startswith("series/"):
                self.rec.send_columns(entity, indexes, rr.Scalars.columns(scalars=v))
                continue
            if entity != "plane/robot":
                self.rec.send_columns(
                    entity, indexes, rr.Points3D.columns(positions=_on_plane(v, entity)))
                continue
            self.rec.send_columns(
                entity, indexes, rr.Cylinders3D.columns(centers=_on_plane(v, entity)))
            self.rec.send_columns(
                "plane/trail", indexes, rr.Points3D.columns(positions=_on_plane(v, "plane/trail")))
            heading = self.base_radius * np.column_stack(
                (np.cos(v[:, 2]), np.sin(v[:, 2]), np.zeros(len(v))))
            self.rec.send_columns(
                "plane/robot/heading", indexes,
                rr.Arrows3D.columns(vectors=heading, origins=_on_plane(v, "plane/robot/heading")),
            )

    def event(self, t: float, session_t: float, kind: str, detail: str) -> None:
        """One session event as a text log line."""
        self.rec.set_time(TIMELINE, duration=t)
        self.rec.set_time("session_time", duration=session_t)
        level = "WARN" if kind in SAFETY_EVENTS else "INFO"
        text = f"{kind}: {detail}" if detail else kind
        self.rec.log("events", self.rr.TextLog(text, level=level))

    def close(self) -> None:
        """Flushes and closes the sinks (the file gets its footer). ``OSError`` in one line
        when the viewer could not take the data (closed, or never started)."""
        try:
            self.rec.flush()
        except RuntimeError as exc:
            self.rec.disconnect()
            first = next((line.strip() for line in str(exc).splitlines() if line.strip()), "")
            raise OSError(
                f"--view: the recording did not reach the Rerun viewer: {first}"
            ) from None
        self.rec.disconnect()


#: Height of each of the plane's entities over z = 0, m: only so that they are drawn in this
#: order (the reference curve lowest, the estimate on top).
_PLANE_Z = {
    "plane/reference_path": 0.0, "plane/robot": 0.0, "plane/trail": 0.003,
    "plane/robot/heading": 0.008, "plane/reference": 0.03, "plane/measured": 0.031,
    "plane/estimate": 0.032,
}


def _on_plane(poses: np.ndarray, entity: str) -> np.ndarray:
    """``(n, 3)`` poses [x, y, ψ] → points [x, y, z] of the entity's layer."""
    xy = np.asarray(poses, dtype=float)[:, :2]
    return np.column_stack((xy, np.full(len(xy), _PLANE_Z[entity])))


def _pose_rows(prefix: str, values: np.ndarray) -> dict[str, np.ndarray]:
    return {f"{prefix}/{a}": values[:, i] for i, a in enumerate(AXES)}


def estimates_delay(scenario: Mapping[str, Any]) -> bool:
    """Whether the scenario's controller learns its delay (``[controller.delay_estimation]``):
    only then are the delay series shown (every run and every telemetry frame carries a
    delay, the configured one at confidence 0 without estimation)."""
    return scenario.get("controller", {}).get("delay_estimation") is not None


def simulation_rows(run: Mapping[str, Any], delay: bool = True) -> dict[str, np.ndarray]:
    """The entities of a ``_native.simulate`` result, one value per step."""
    rows: dict[str, np.ndarray] = {
        "plane/robot": np.asarray(run["pose"], dtype=float),
        "plane/reference": np.asarray(run["reference"], dtype=float),
        "plane/estimate": np.asarray(run["estimate"], dtype=float),
        "plane/measured": np.asarray(run["measured"], dtype=float),
    }
    rows.update(_pose_rows("series/error", np.asarray(run["error"], dtype=float)))
    for kind, key in COMMAND_KINDS:
        u = np.asarray(run[key], dtype=float)
        for i, a in enumerate(COMMAND_AXES):
            rows[f"series/command/{a}/{kind}"] = u[:, i]
    for kind, key in (("predicted", "predicted_disturbance"), ("true", "disturbance")):
        d = np.asarray(run[key], dtype=float)
        for i, a in enumerate(AXES):
            rows[f"series/disturbance/{a}/{kind}"] = d[:, i]
    for name, key in DELAY_KEYS:
        if delay and key in run:
            rows[f"series/delay/{name}"] = np.asarray(run[key], dtype=float)
    return rows


def record_simulation(
    run: Mapping[str, Any], scenario: Mapping[str, Any], *, view: bool, rrd: str | None,
    name: str,
) -> None:
    """Logs a finished simulation (the result of ``_native.simulate``) in one go."""
    rec = Recording(name, view=view, rrd=rrd, stream=False, path=np.asarray(run["reference"]),
                    base_radius=scenario["robot"]["base_radius"],
                    delay=estimates_delay(scenario))
    try:
        t = np.asarray(run["t"], dtype=float)
        rec.send(t, np.arange(len(t)), simulation_rows(run, estimates_delay(scenario)))
    finally:
        rec.close()


class LiveView:
    """The view of a ``stream`` session, fed by :class:`~omniadrc.link.session.Session` as it
    runs (its hooks: :meth:`pose`, :meth:`telemetry`, :meth:`step`, :meth:`event`).

    ``truth``: the session has the true pose (lockstep with the simulated robot), which
    :meth:`step` logs; otherwise the robot is the measured pose and the error the board's
    estimate minus the reference. Rows are buffered and sent every :data:`FLUSH_INTERVAL`
    s of wall time. No hook ever raises: the first error is reported once on stderr and the
    view is off from then on."""

    def __init__(
        self, recording: Recording, scenario: Mapping[str, Any], *, truth: bool,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        from omniadrc import _native

        self.recording = recording
        self.ts = float(scenario["run"]["sample_time"])
        self.truth = truth
        self.clock = clock
        self.failed: str | None = None
        self.reference = _native.Reference.of_scenario(scenario)
        self._wrap = _native.wrap_angle
        self._poses: dict[int, tuple[float, float, float]] = {}
        self._base: dict[str, int] | None = None
        #: Rows buffered until the next flush: one list per telemetry (see :meth:`_telemetry`)
        #: and per lockstep step (k, pose, reference, error).
        self._board: list[list[float]] = []
        self._truth: list[list[float]] = []
        #: The board estimates its delay (the telemetry's estimate is then shown).
        self._delay = estimates_delay(scenario)
        self._flags = _native.STATE_FLAGS
        self._next_flush = clock() + FLUSH_INTERVAL

    # -- hooks (never raise) -------------------------------------------------------------------

    def pose(self, msg: Mapping[str, Any]) -> None:
        """A pose sent to the board (its measured pose, shown when the telemetry for it comes)."""
        if self.failed is None:
            self._guard(self._pose, msg)

    def telemetry(self, m: Mapping[str, Any], rtt_s: float | None, missing_replies: int) -> None:
        """A telemetry message from the board (safety reports included: those only set the
        counters' base); ``rtt_s``: its pose's round trip, s."""
        if self.failed is None:
            self._guard(self._telemetry, m, rtt_s, missing_replies)

    def step(
        self, k: int, pose: list[float], reference: list[float], error: list[float],
    ) -> None:
        """One lockstep step of the simulated robot: its true pose, the reference and the
        tracking error at t = k·T_s."""
        if self.failed is None:
            self._guard(self._step, k, pose, reference, error)

    def event(self, run_t: float, session_t: float, kind: str, detail: str) -> None:
        """A session event (``run_t``: the run's time, 0 before the run starts)."""
        if self.failed is None:
            self._guard(self.recording.event, run_t, session_t, kind, detail)

    def close(self) -> None:
        """Sends what is buffered and closes the recording."""
        if self.failed is None:
            self._guard(self._flush)
        try:
            self.recording.close()
        except Exception as exc:  # the session is over; still never a traceback for the view
            self._report(exc)

    # -- internals -----------------------------------------------------------------------------

    def _guard(self, fn: Callable[..., None], *args: Any) -> None:
        try:
            fn(*args)
            if self.clock() >= self._next_flush:
                self._flush()
        except Exception as exc:
            self._report(exc)

    def _report(self, exc: BaseException) -> None:
        if self.failed is None:
            self.failed = f"{type(exc).__name__}: {exc}"
            print(
                f"omniadrc: view: logging failed ({' '.join(self.failed.split())}); the "
                "session goes on without the view", file=sys.stderr,
            )

    def _flush(self) -> None:
        self._next_flush = self.clock() + FLUSH_INTERVAL
        board, self._board = self._board, []
        truth, self._truth = self._truth, []
        if board:
            a = np.asarray(board, dtype=float)
            k = a[:, 0].astype(np.int64)
            rows = {"plane/estimate": a[:, 1:4], "plane/measured": a[:, 4:7]}
            col = 7
            for kind, _ in COMMAND_KINDS:
                for a_name in COMMAND_AXES:
                    rows[f"series/command/{a_name}/{kind}"] = a[:, col]
                    col += 1
            for a_name in AXES:
                rows[f"series/disturbance/{a_name}/predicted"] = a[:, col]
                col += 1
            for name, _ in DELAY_KEYS:
                if self._delay:
                    rows[f"series/delay/{name}"] = a[:, col]
                col += 1
            for name in _LINK_SERIES:
                rows[f"series/link/{name}"] = a[:, col]
                col += 1
            if not self.truth:
                rows.update(self._truth_rows(a[:, col:col + 3], a[:, col + 3:col + 6],
                                             a[:, col + 6:col + 9]))
            self.recording.send(k * self.ts, k, rows)
        if truth:
            a = np.asarray(truth, dtype=float)
            k = a[:, 0].astype(np.int64)
            self.recording.send(k * self.ts, k, self._truth_rows(a[:, 1:4], a[:, 4:7], a[:, 7:10]))

    @staticmethod
    def _truth_rows(
        pose: np.ndarray, reference: np.ndarray, error: np.ndarray,
    ) -> dict[str, np.ndarray]:
        rows = {"plane/robot": pose, "plane/reference": reference}
        rows.update(_pose_rows("series/error", error))
        return rows

    def _pose(self, msg: Mapping[str, Any]) -> None:
        if len(self._poses) > 4096:  # poses never answered (a lossy link): forget the oldest
            for seq in sorted(self._poses)[:2048]:
                del self._poses[seq]
        self._poses[int(msg["seq"])] = (float(msg["x"]), float(msg["y"]), float(msg["psi"]))

    def _telemetry(self, m: Mapping[str, Any], rtt_s: float | None, missing: int) -> None:
        counters = m["counters"]
        if self._base is None:
            self._base = dict(counters)
        flags = m["state_flags"]
        if flags & self._flags["safety_report"]:
            return  # it answers no pose
        measured = self._poses.pop(int(m["pose_seq"]), None)
        if not flags & self._flags["running"]:
            return
        k = int(m["step"])
        if measured is None or flags & self._flags["occluded"]:
            measured = _NAN3
        delay = [m.get(key, math.nan) for _, key in DELAY_KEYS]
        base = self._base
        row = [
            k, *m["estimate"], *measured, *m["command_unsaturated"], *m["command"],
            *m["applied"], *m["predicted_disturbance"], *delay,
            math.nan if rtt_s is None else 1e3 * rtt_s,
            *(sum(counters[c] - base[c] for c in keys) for _, keys in LINK_COUNTERS),
            missing,
        ]
        if not self.truth:
            # a live source: the robot is the measured pose, the error the board's estimate
            # minus the reference (the true pose is unknown)
            ref, _ = self.reference.sample(k * self.ts)
            est = m["estimate"]
            error = (est[0] - ref[0], est[1] - ref[1], float(self._wrap(est[2] - ref[2])))
            row += [*measured, *ref, *error]
        self._board.append(row)

    def _step(self, k: int, pose: list[float], reference: list[float], error: list[float]) -> None:
        self._truth.append([k, *pose, *reference, *error])


_NAN3 = (math.nan, math.nan, math.nan)
_LINK_SERIES = ("rtt_ms", *(name for name, _ in LINK_COUNTERS), "missing_replies")


def open_live(args: Any, scenario: Mapping[str, Any], *, truth: bool, name: str) -> LiveView | None:
    """The :class:`LiveView` that ``stream --view/--rrd`` asked for, or ``None``.
    :class:`MissingExtra` without the extra."""
    if not wanted(args):
        return None
    rec = Recording(name, view=bool(args.view), rrd=args.rrd, stream=True,
                    path=reference_path(scenario),
                    base_radius=scenario["robot"]["base_radius"], delay=estimates_delay(scenario))
    return LiveView(rec, scenario, truth=truth)


def reference_path(scenario: Mapping[str, Any]) -> np.ndarray:
    """The scenario's reference ξ*(t) over its duration (the core's reference, at most
    20,000 samples), ``(n, 3)``."""
    from omniadrc import _native

    ts = float(scenario["run"]["sample_time"])
    duration = float(scenario["run"]["duration"])
    n = max(2, min(20_000, round(duration / ts) + 1))
    path, _ = _native.Reference.of_scenario(scenario).sample_many(np.linspace(0.0, duration, n))
    return np.asarray(path, dtype=float)
