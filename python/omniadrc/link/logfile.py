"""Session logs: everything a ``stream`` session sees, as JSON Lines.

One JSON object per line, each with ``"kind"`` and ``"t"`` (host monotonic time in seconds
since the session started; the clock of every record of one file):

``header``
    ``version`` (1), ``created`` (ISO 8601 UTC), ``port``, ``source``, ``scenario`` (the
    normalised scenario dict), ``config`` (the ``set_config`` message sent), ``trajectory``
    (the ``start_trajectory`` message), ``faults`` (the parsed specification), ``lockstep``.
``pose``
    A pose sample as the source delivered it (before fault injection): ``msg`` (the ``pose``
    message dict: ``seq``, ``host_time_us``, ``x``, ``y``, ``psi``, ``valid``), ``fault``
    (list of injected faults, e.g. ``["nan:x"]``, ``["dropped"]``), ``phase`` (``preroll``,
    ``run``, or ``shutdown``: hold poses after the stop that keep the link alive).
``rx``
    A board message: ``msg`` is the decoded dict (``telemetry``, ``ack``, ``heartbeat_echo``) or
    an error record (``{"type": "error", …}``).
``tx``
    A command or heartbeat sent: ``msg``.
``sim``
    With ``--source sim``, the simulated robot at step ``k``: ``time`` (robot time, s),
    ``pose`` (true pose), ``reference``, ``error`` (ξ − ξ*, ψ wrapped), ``applied`` (the
    command the plant received), ``measured`` (or null when dropped).
``event``
    A link or session event: ``event`` (``opened``, ``link_lost``, ``link_restored``,
    ``armed``, ``started``, ``board_disarmed``, ``stopped``, ``disarmed``, ``blackout_start``,
    ``blackout_end``, ``missing_reply``, …) and ``detail``.
``summary``
    Last line: ``metrics`` (as ``simulate --json``), ``link``, ``safety``, ``timing``
    (inter-arrival jitter p50/p99/max and RTT, ms), ``counts``.

Non-finite floats are written as ``null`` (strict JSON) and read back as NaN in numeric
arrays. :func:`read_log` loads a file; :func:`log_to_run` turns it into the arrays that
:func:`omniadrc.plots.plot_run` draws.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import threading
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

LOG_VERSION = 1


def _safe(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): _safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return _safe(value.tolist())
    if isinstance(value, np.floating):
        return _safe(float(value))
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, bytes):
        return value.hex()
    return value


class LogWriter:
    """Appends records to a JSON Lines file.

    The log survives a crash of the host up to the last second: what was written is handed to
    the operating system at least every ``flush_interval`` s (on the next record, and by a
    background timer when no record comes), and :meth:`close` syncs the file to the disk
    (``fsync``). A ``kill -9`` loses at most the last ``flush_interval`` s of records."""

    def __init__(self, path: str | os.PathLike[str], flush_interval: float = 0.5) -> None:
        if flush_interval <= 0:
            raise ValueError(f"flush_interval must be > 0, got {flush_interval}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh: IO[str] | None = open(self.path, "w", encoding="utf-8")
        self.records = 0
        self.flush_interval = flush_interval
        self._lock = threading.Lock()
        self._dirty = False
        self._last_flush = time.monotonic()
        self._closed = threading.Event()
        self._timer = threading.Thread(target=self._flush_periodically, daemon=True,
                                       name="omniadrc-log-flush")
        self._timer.start()

    def _flush_periodically(self) -> None:
        while not self._closed.wait(self.flush_interval):
            with self._lock:
                if self._fh is not None and self._dirty:
                    self._flush_locked()

    def _flush_locked(self) -> None:
        assert self._fh is not None
        self._fh.flush()
        self._dirty = False
        self._last_flush = time.monotonic()

    def write(self, kind: str, t: float, **fields: Any) -> None:
        """Writes one record."""
        record = {"kind": kind, "t": round(t, 6), **fields}
        line = json.dumps(_safe(record), separators=(",", ":")) + "\n"
        with self._lock:
            if self._fh is None:
                return
            self._fh.write(line)
            self.records += 1
            self._dirty = True
            if time.monotonic() - self._last_flush >= self.flush_interval:
                self._flush_locked()

    def header(self, **fields: Any) -> None:
        """Writes the header record."""
        created = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
        self.write("header", 0.0, version=LOG_VERSION, created=created, **fields)

    def flush(self) -> None:
        """Flushes the file."""
        with self._lock:
            if self._fh is not None:
                self._flush_locked()

    def close(self) -> None:
        """Flushes, syncs to the disk (``fsync``) and closes the file (idempotent)."""
        self._closed.set()
        with self._lock:
            if self._fh is not None:
                self._fh.flush()
                os.fsync(self._fh.fileno())
                self._fh.close()
                self._fh = None

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def iter_records(path: str | os.PathLike[str]) -> Iterator[dict[str, Any]]:
    """The records of a log file; ``ValueError`` naming the line of a malformed record."""
    with open(path, encoding="utf-8") as fh:
        for n, line in enumerate(fh, start=1):
            line = line.strip()
            if not line:
                continue
            try:
                record = json.loads(line)
            except json.JSONDecodeError as exc:
                raise ValueError(f"{path}:{n}: not a JSON record ({exc.msg})") from None
            if not isinstance(record, dict) or "kind" not in record:
                raise ValueError(f"{path}:{n}: a record must be an object with a 'kind'")
            yield record


@dataclass
class SessionLog:
    """A log file loaded into lists of records by kind."""

    path: Path
    header: dict[str, Any]
    poses: list[dict[str, Any]] = field(default_factory=list)
    telemetry: list[dict[str, Any]] = field(default_factory=list)
    received: list[dict[str, Any]] = field(default_factory=list)
    sent: list[dict[str, Any]] = field(default_factory=list)
    sim: list[dict[str, Any]] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    summary: dict[str, Any] | None = None

    @property
    def sample_time(self) -> float:
        """The scenario's T_s (s), 0.005 when the header has none."""
        scenario = self.header.get("scenario") or {}
        return float((scenario.get("run") or {}).get("sample_time", 0.005))


def read_log(path: str | os.PathLike[str]) -> SessionLog:
    """Loads a session log (``ValueError`` if it is not one)."""
    records = iter_records(path)
    first = next(records, None)
    if first is None or first.get("kind") != "header":
        raise ValueError(f"{path}: not an omniadrc session log (no header record)")
    if first.get("version") != LOG_VERSION:
        raise ValueError(f"{path}: log version {first.get('version')}, expected {LOG_VERSION}")
    log = SessionLog(path=Path(path), header=first)
    for r in records:
        kind = r["kind"]
        if kind == "pose":
            log.poses.append(r)
        elif kind == "rx":
            log.received.append(r)
            if (r.get("msg") or {}).get("type") == "telemetry":
                log.telemetry.append(r)
        elif kind == "tx":
            log.sent.append(r)
        elif kind == "sim":
            log.sim.append(r)
        elif kind == "event":
            log.events.append(r)
        elif kind == "header_extra":
            log.header.update({k: v for k, v in r.items() if k not in ("kind", "t")})
        elif kind == "summary":
            log.summary = r
    return log


def _rows(values: list[Any]) -> np.ndarray:
    """A list of 3-vectors (None = NaN) as an (n, 3) float array."""
    if not values:
        return np.zeros((0, 3))
    return np.array(
        [[np.nan if v is None else float(v) for v in (row or [None] * 3)] for row in values],
        dtype=float,
    )


def log_to_run(log: SessionLog) -> dict[str, Any]:
    """The arrays :func:`omniadrc.plots.plot_run` draws, from a session log.

    With simulated-robot records (``--source sim``): the true pose, the reference and the
    error the simulator computed, with the board's telemetry of the same steps. Otherwise
    (a real robot): the measured pose of each step's pose sample, the reference of the
    board's step time computed by the core's reference (``omniadrc._native.Reference``), and
    their difference (ψ wrapped by the core's ``wrap_angle``).
    """
    from omniadrc import _native

    tele = [r["msg"] for r in log.telemetry]
    running = [m for m in tele if m["state_flags"] & _native.STATE_FLAGS["running"]]
    ts = log.sample_time
    run: dict[str, Any] = {}
    if log.sim:
        run["t"] = np.array([float(r["time"]) for r in log.sim])
        run["pose"] = _rows([r["pose"] for r in log.sim])
        run["reference"] = _rows([r["reference"] for r in log.sim])
        run["error"] = _rows([r["error"] for r in log.sim])
        run["applied"] = _rows([r["applied"] for r in log.sim])
        run["measured"] = _rows([r.get("measured") for r in log.sim])
        by_step = {m["step"]: m for m in running}
        steps = [int(r["k"]) for r in log.sim]
        zero = [0.0, 0.0, 0.0]
        for key in ("command", "command_unsaturated", "estimate", "predicted_disturbance"):
            run[key] = _rows([by_step.get(k, {}).get(key, zero) for k in steps])
    else:
        poses = {r["msg"]["seq"]: r["msg"] for r in log.poses}
        run["t"] = np.array([m["step"] * ts for m in running])
        measured = []
        for m in running:
            p = poses.get(m["pose_seq"])
            if p is None or not p.get("valid", False):
                measured.append(None)
            else:
                measured.append([p["x"], p["y"], p["psi"]])
        run["pose"] = _rows(measured)
        run["measured"] = run["pose"]
        reference = _reference_from_header(log.header)
        if reference is not None and len(run["t"]):
            ref, _ = reference.sample_many(run["t"])
            run["reference"] = np.asarray(ref, dtype=float)
        else:
            run["reference"] = np.full((len(run["t"]), 3), np.nan)
        err = run["pose"] - run["reference"]
        if len(err):
            err[:, 2] = np.asarray(_native.wrap_angle(err[:, 2]), dtype=float)
        run["error"] = err
        keys = ("command", "command_unsaturated", "estimate", "predicted_disturbance", "applied")
        for key in keys:
            run[key] = _rows([m[key] for m in running])
    # The board reports ρ̂0 only through the prediction F̂(t+τ); plot that as the estimate.
    run["disturbance_estimate"] = run["predicted_disturbance"]
    return run


def _reference_from_header(header: Mapping[str, Any]) -> Any:
    """The core reference of the trajectory the session started (None if unknown)."""
    from omniadrc import _native

    start = header.get("trajectory") or {}
    traj = start.get("trajectory") or {}
    kind = traj.get("kind")
    if kind == "paper_experiment":
        return _native.Reference.paper_experiment()
    if kind == "paper_simulation":
        return _native.Reference.paper_simulation()
    if kind == "constant":
        return _native.Reference.constant([traj["x"], traj["y"], traj["psi"]])
    if kind == "lissajous":
        heading = traj["heading"]
        return _native.Reference.lissajous(
            traj["ax"], traj["ay"], traj["wx"], traj["wy"],
            center_x=traj["cx"], center_y=traj["cy"], phase_x=traj["phx"], phase_y=traj["phy"],
            heading=heading,
        )
    return None


def percentile_summary(values_s: list[float] | np.ndarray) -> dict[str, float | int | None]:
    """``{n, p50, p99, max, mean}`` of durations given in seconds, reported in ms."""
    a = np.asarray(values_s, dtype=float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {"n": 0, "p50": None, "p99": None, "max": None, "mean": None}
    ms = a * 1e3
    return {
        "n": int(a.size),
        "p50": float(np.percentile(ms, 50)),
        "p99": float(np.percentile(ms, 99)),
        "max": float(ms.max()),
        "mean": float(ms.mean()),
    }
