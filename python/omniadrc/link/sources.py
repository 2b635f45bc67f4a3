"""Pose sources for ``omniadrc stream``: where the robot's pose comes from.

* :class:`SimSource` (``--source sim``): the simulator's robot (plant, disturbances, noise:
  the Rust code of ``omniadrc simulate`` through :class:`omniadrc._native.SimWorld`), stepped in
  lockstep with the board: pose k out, the board's command for pose k in, one T_s of plant.
  The board's delay line imposes τ_b = ``controller.delay``; the plant's own delay model
  (``plant.delay``: mismatch, jitter, trace) is kept by giving the board's ``applied`` command
  an extra delay τ_plant − τ_b ≥ 0, so the plant is the one of ``simulate``. A model that can
  be shorter than τ_b cannot be played on top of the board's delay and is refused
  (``stream --plant-delay board`` replaces it with the board's delay instead).
* :class:`MocapSource` (``--source mocap``): the ``motioncapture`` package (libmotioncapture:
  ``vicon``, ``optitrack``, ``qualisys``, ``vrpn``, ``mock``). Extra ``omniadrc[mocap]``.
* :class:`ViconSource` (``--source vicon``): VICON DataStream through ``pyvicon-datastream``
  (millimetres → metres). Extra ``omniadrc[vicon]``.
* :class:`ReplaySource` (``--source replay``): the poses of a session log, at their original
  pace or as fast as the board answers (lockstep).

Real-time sources run at their own rate; :meth:`RealtimeSource.next_sample` blocks until the
next sample, timestamps it with the host's monotonic clock, and when the host fell behind
returns only the newest (the ones skipped are counted in ``skipped``). An occluded subject
gives an invalid sample (``valid = False``), never a zero pose.
"""

from __future__ import annotations

import importlib
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from omniadrc.link.errors import LinkError, MissingExtraError


@dataclass
class Sample:
    """One pose sample: capture time ``t`` (host monotonic, s), pose (m, m, rad), validity."""

    t: float
    x: float
    y: float
    psi: float
    valid: bool

    @staticmethod
    def occluded(t: float) -> Sample:
        """An invalid sample (subject not seen) at time ``t``."""
        return Sample(t, math.nan, math.nan, math.nan, False)


def require(module: str, extra: str) -> Any:
    """Imports an optional driver; :class:`MissingExtraError` naming the extra if absent."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise MissingExtraError(module, extra) from None


# -- orientation ---------------------------------------------------------------------------


def yaw_from_quaternion_wxyz(w: float, x: float, y: float, z: float) -> float:
    """Heading ψ (rotation about the world z axis, rad) of a unit quaternion (w, x, y, z):
    ``atan2(2(wz + xy), 1 − 2(y² + z²))``, the yaw of a Z-Y-X decomposition."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def rotation_from_quaternion_wxyz(w: float, x: float, y: float, z: float) -> np.ndarray:
    """The rotation matrix (body → world, row-major) of a unit quaternion (w, x, y, z)."""
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quaternion_order(quaternion: Any, matrix: Any, tolerance: float = 1e-3) -> str:
    """Which component order, ``"xyzw"`` or ``"wxyz"``, makes ``quaternion`` (4 numbers) the
    rotation ``matrix`` (3×3 row-major, body → world). The VICON DataStream SDK documents
    (x, y, z, w); pyvicon-datastream's docstring says (w, x, y, z) while its code passes the
    SDK's array through, so the order is checked against the matrix instead of trusted.
    ``ValueError`` when neither order matches (inconsistent data)."""
    q = [float(v) for v in quaternion]
    r = np.asarray(matrix, dtype=float).reshape(3, 3)
    candidates = {
        "xyzw": rotation_from_quaternion_wxyz(q[3], q[0], q[1], q[2]),
        "wxyz": rotation_from_quaternion_wxyz(q[0], q[1], q[2], q[3]),
    }
    errors = {k: float(np.abs(m - r).max()) for k, m in candidates.items()}
    best = min(errors, key=lambda k: errors[k])
    if errors[best] > tolerance:
        raise ValueError(
            f"the segment quaternion {q} matches its rotation matrix in neither component "
            f"order (errors {errors})"
        )
    return best


def yaw_from_quaternion(quaternion: Any, order: str) -> float:
    """ψ of a quaternion given in ``order`` (``"xyzw"`` or ``"wxyz"``)."""
    q = [float(v) for v in quaternion]
    if order == "xyzw":
        return yaw_from_quaternion_wxyz(q[3], q[0], q[1], q[2])
    if order == "wxyz":
        return yaw_from_quaternion_wxyz(q[0], q[1], q[2], q[3])
    raise ValueError(f"quaternion order must be 'xyzw' or 'wxyz', got {order!r}")


# -- real-time sources ------------------------------------------------------------------------


class RealtimeSource:
    """A source that delivers samples at its own rate (base class)."""

    name = "realtime"
    lockstep = False

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self.clock = clock
        self.skipped = 0
        self.samples = 0

    def next_sample(self) -> Sample:
        """Blocks until the next sample and returns it (the newest if several are due)."""
        raise NotImplementedError

    def preroll_sample(self) -> Sample:
        """A sample for the link check before the trajectory (live sources: the next one)."""
        return self.next_sample()

    def close(self) -> None:
        """Releases the driver."""


class MocapSource(RealtimeSource):
    """A rigid body of a motion-capture system through ``motioncapture``.

    ``system`` is ``vicon``, ``optitrack``, ``qualisys``, ``vrpn`` or ``mock``; ``host`` the
    server's address; ``subject`` the rigid body's name. The ``mock`` system serves the rigid
    bodies given as ``mock_bodies`` (``"name(x,y,z,qw,qx,qy,qz);…"``, metres), or the subject at
    ``mock_pose`` (x, y, ψ) when not given, at ``mock_rate`` Hz. Positions are metres (the
    library converts); the quaternion has named components ``w, x, y, z``, so its order is not
    in doubt. A subject missing from a frame is occluded.

    The library runs in a process of its own (``mocap_worker.py``): its ``connect`` and
    ``waitForNextFrame`` block with the interpreter lock held and no time limit. A server that
    does not answer within ``connect_timeout`` s, or that sends no frame for
    ``frame_timeout`` s, is a :class:`LinkError` saying so; the worker is stopped.
    """

    name = "mocap"
    SYSTEMS = ("vicon", "optitrack", "qualisys", "vrpn", "mock")

    def __init__(
        self,
        system: str,
        subject: str,
        host: str | None = None,
        mock_bodies: str | None = None,
        mock_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
        mock_rate: float = 200.0,
        clock: Callable[[], float] = time.monotonic,
        connect_timeout: float = 5.0,
        frame_timeout: float = 2.0,
    ) -> None:
        super().__init__(clock)
        if system not in self.SYSTEMS:
            raise ValueError(f"--system must be one of {', '.join(self.SYSTEMS)}, got {system!r}")
        require("motioncapture", "mocap")
        self.subject = subject
        self.system = system
        self.host = host
        self.frame_timeout = frame_timeout
        cfg: dict[str, str] = {}
        if system == "mock":
            if mock_bodies is None:
                x, y, psi = mock_pose
                mock_bodies = (
                    f"{subject}({x:.9g},{y:.9g},0,{math.cos(psi / 2):.9g},0,0,"
                    f"{math.sin(psi / 2):.9g})"
                )
            cfg["rigid_bodies"] = mock_bodies
            cfg["frequency"] = str(max(1, round(mock_rate)))
        else:
            if not host:
                raise ValueError(f"--host is required for --system {system}")
            cfg["hostname"] = host
        self._where = f"motion capture {system}" + (f" at {host}" if host else "")
        self._buffer = b""
        self._lines: list[str] = []
        self._proc = _start_worker(system, cfg, subject)
        line = self._next_line(connect_timeout)
        if line is None:
            self.close()
            raise LinkError(
                f"{self._where}: no connection within {connect_timeout:g} s (is the server "
                "running, and its address and port right and reachable from here?)"
            )
        if line != "ready":
            self.close()
            raise LinkError(f"{self._where}: {line.removeprefix('error ')}")

    def _read(self, timeout: float) -> bool:
        """Reads what the worker wrote within ``timeout`` s into :attr:`_lines`; False when
        nothing came (timeout) or the worker ended (then an ``error …`` line is queued)."""
        import os
        import select

        assert self._proc is not None and self._proc.stdout is not None
        fd = self._proc.stdout.fileno()
        ready, _, _ = select.select([fd], [], [], max(0.0, timeout))
        if not ready:
            return False
        chunk = os.read(fd, 65536)
        if not chunk:
            if not self._lines or not self._lines[-1].startswith("error"):
                self._lines.append(
                    f"error the motioncapture worker ended (status {self._proc.wait()})"
                )
            return False
        self._buffer += chunk
        *done, self._buffer = self._buffer.split(b"\n")
        self._lines.extend(d.decode(errors="replace") for d in done if d)
        return True

    def _next_line(self, timeout: float) -> str | None:
        """The worker's next line within ``timeout`` s (None on timeout)."""
        deadline = time.monotonic() + timeout
        while not self._lines:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self._read(left)
        return self._lines.pop(0)

    def next_sample(self) -> Sample:
        while self._read(0.0):
            pass
        # The host fell behind: only the newest frame counts.
        if len(self._lines) > 1 and not self._lines[-1].startswith("error"):
            self.skipped += len(self._lines) - 1
            self._lines = self._lines[-1:]
        line = self._next_line(self.frame_timeout)
        if line is None:
            raise LinkError(f"{self._where}: no frame for {self.frame_timeout:g} s")
        kind, _, rest = line.partition(" ")
        if kind == "error":
            raise LinkError(f"{self._where}: {rest}")
        self.samples += 1
        values = [float(v) for v in rest.split()]
        t = values[0]
        if kind != "frame":
            return Sample.occluded(t)
        x, y, qw, qx, qy, qz = values[1:7]
        return Sample(t, x, y, yaw_from_quaternion_wxyz(qw, qx, qy, qz), True)

    def close(self) -> None:
        """Stops the worker."""
        proc = getattr(self, "_proc", None)
        if proc is None:
            return
        self._proc = None
        if proc.poll() is None:
            proc.kill()
        proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()


def _start_worker(system: str, cfg: dict[str, str], subject: str) -> Any:
    """Starts ``mocap_worker.py`` with this interpreter (it dies with its parent)."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    from omniadrc.link.emulator import die_with_parent

    script = Path(__file__).with_name("mocap_worker.py")
    return subprocess.Popen(
        [*die_with_parent(), sys.executable, "-u", str(script), system, json.dumps(cfg),
         subject],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
    )


class ViconSource(RealtimeSource):
    """A VICON subject's root segment through ``pyvicon-datastream`` (DataStream SDK).

    Translation in millimetres → metres; yaw from the segment's global rotation quaternion,
    whose component order is checked against the global rotation matrix on the first frames
    (see :func:`quaternion_order`). An occluded segment (the SDK returns None) is an invalid
    sample. Pull mode: each call takes the newest frame; frame numbers that jump count as
    ``skipped``.
    """

    name = "vicon"

    def __init__(
        self, host: str, subject: str, clock: Callable[[], float] = time.monotonic,
        frame_timeout: float = 2.0,
    ) -> None:
        super().__init__(clock)
        self.frame_timeout = frame_timeout
        pv = require("pyvicon_datastream", "vicon")
        self.pv = pv
        self.client = pv.PyViconDatastream()
        result = self.client.connect(host)
        if result != pv.Result.Success:
            raise LinkError(f"VICON DataStream at {host}: {result.name}")
        self.client.enable_segment_data()
        self.client.set_stream_mode(pv.StreamMode.ClientPull)
        self.subject = subject
        self.segment: str | None = None
        self.order: str | None = None
        self.last_frame: int | None = None

    def next_sample(self) -> Sample:
        pv = self.pv
        deadline = time.monotonic() + self.frame_timeout
        while self.client.get_frame() != pv.Result.Success:
            if time.monotonic() > deadline:
                raise LinkError(f"VICON DataStream: no frame for {self.frame_timeout:g} s")
            time.sleep(0.0005)
        t = self.clock()
        self.samples += 1
        frame = int(self.client.get_frame_number())
        if self.last_frame is not None and frame > self.last_frame + 1:
            self.skipped += frame - self.last_frame - 1
        self.last_frame = frame
        if self.segment is None:
            self.segment = self.client.get_subject_root_segment_name(self.subject)
            if not self.segment:
                raise LinkError(f"VICON: no subject named {self.subject!r}")
        tr = self.client.get_segment_global_translation(self.subject, self.segment)
        quat = self.client.get_segment_global_quaternion(self.subject, self.segment)
        if tr is None or quat is None:
            return Sample.occluded(t)
        if self.order is None:
            matrix = self.client.get_segment_global_rotation_matrix(self.subject, self.segment)
            if matrix is None:
                return Sample.occluded(t)
            try:
                self.order = quaternion_order(quat, matrix)
            except ValueError as exc:
                raise LinkError(f"VICON: {exc}") from None
        x, y = float(tr[0]) / 1000.0, float(tr[1]) / 1000.0
        psi = yaw_from_quaternion(quat, self.order)
        return Sample(t, x, y, psi, True)

    def close(self) -> None:
        try:
            self.client.disconnect()
        except Exception:  # noqa: BLE001 - a failing disconnect must not hide the run's result
            pass


class ReplaySource(RealtimeSource):
    """The poses of a session log (its ``run`` phase), replayed at their original pace
    (``speed`` × faster; ``speed = 0`` or ``lockstep=True`` sends each as soon as the board
    answered the previous one). Original validity is kept. At a pace, times are re-stamped
    with the host clock; in lockstep a sample's time is the log's own, relative to its first
    pose (seconds), and the session runs on that virtual time as it does with the simulated
    robot, so a lockstep replay does not depend on how fast the host or the board runs."""

    name = "replay"

    def __init__(
        self,
        path: str,
        speed: float = 1.0,
        lockstep: bool = False,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(clock)
        from omniadrc.link.logfile import read_log

        log = read_log(path)
        poses = [r["msg"] for r in log.poses if r.get("phase", "run") == "run"]
        if not poses:
            raise ValueError(f"{path}: the log holds no poses of a run to replay")
        self.poses = poses
        self.header = log.header
        self.lockstep = lockstep or speed == 0
        self.speed = speed
        self.index = 0
        self._t0: float | None = None
        self._first_us = int(poses[0]["host_time_us"])

    @property
    def remaining(self) -> int:
        """Samples not yet delivered."""
        return len(self.poses) - self.index

    def _log_time(self, p: dict[str, Any]) -> float:
        """The pose's time in the log relative to its first pose, s."""
        return (int(p["host_time_us"]) - self._first_us) * 1e-6

    def _sample(self, p: dict[str, Any], t: float) -> Sample:
        def f(v: Any) -> float:
            return math.nan if v is None else float(v)

        return Sample(t, f(p["x"]), f(p["y"]), f(p["psi"]), bool(p["valid"]))

    def preroll_sample(self) -> Sample:
        """The log's first pose, without consuming it (at the log's pace unless lockstep)."""
        if not self.lockstep and len(self.poses) > 1:
            dt = (int(self.poses[1]["host_time_us"]) - self._first_us) * 1e-6
            time.sleep(max(0.0, dt / self.speed))
            return self._sample(self.poses[0], self.clock())
        return self._sample(self.poses[0], 0.0 if self.lockstep else self.clock())

    def next_sample(self) -> Sample:
        if self.index >= len(self.poses):
            raise StopIteration
        if self.lockstep:
            p = self.poses[self.index]
            self.index += 1
            self.samples += 1
            return self._sample(p, self._log_time(p))
        now = self.clock()
        if self._t0 is None:
            self._t0 = now
        due = [
            i for i in range(self.index, len(self.poses))
            if (int(self.poses[i]["host_time_us"]) - self._first_us) * 1e-6 / self.speed
            <= now - self._t0
        ]
        if not due:
            wait = (int(self.poses[self.index]["host_time_us"]) - self._first_us) * 1e-6
            time.sleep(max(0.0, wait / self.speed - (now - self._t0)))
            due = [self.index]
        newest = due[-1]
        self.skipped += newest - self.index
        self.index = newest + 1
        self.samples += 1
        return self._sample(self.poses[newest], self.clock())


# -- the simulated robot ------------------------------------------------------------------------


def board_delay_samples(scenario: dict[str, Any]) -> int:
    """The board's imposed delay in samples (what ``set_config`` sends as ``delay_samples``):
    the simulator's rounding of ``controller.delay / run.sample_time``
    (``_native.scenario_delay_samples``); ValueError if it is not a whole number of samples."""
    from omniadrc import _native

    return int(_native.scenario_delay_samples(scenario))


def extra_plant_delay(scenario: dict[str, Any]) -> str | None:
    """A one-line description of the delay the simulated plant adds to the board's, or None
    when the scenario's plant has exactly the board's delay (no ``plant.delay``, or a constant
    equal to ``controller.delay``)."""
    model = scenario["plant"].get("delay")
    tau = float(scenario["controller"]["delay"])
    if model is None or (
        model.get("kind") == "constant" and abs(float(model["value"]) - tau) <= 1e-12
    ):
        return None
    fields = ", ".join(
        f"{k} = {tau:g} (controller.delay)" if k == "nominal" and v is None else f"{k} = {v}"
        for k, v in model.items() if k != "kind"
    )
    return (
        f"the simulated plant adds tau_plant(t) - {tau:g} s to the board's delay "
        f"(plant.delay: {model['kind']}, {fields})"
    )


class SimSource:
    """The simulated robot of a scenario in lockstep with the board (see the module doc).

    ``extra_delay`` describes what the plant adds to the board's delay (None: nothing)."""

    name = "sim"
    lockstep = True

    def __init__(self, scenario: dict[str, Any]) -> None:
        from omniadrc import _native

        try:
            self.world = _native.SimWorld(scenario, board_delay_samples(scenario))
        except ValueError as exc:
            if "plant.delay" not in str(exc):
                raise
            raise ValueError(
                f"{exc} (omniadrc stream --plant-delay board does the latter)"
            ) from None
        self.scenario = scenario
        self.extra_delay = extra_plant_delay(scenario)
        self.skipped = 0

    @property
    def sample_time(self) -> float:
        """T_s, s."""
        return float(self.world.sample_time)

    @property
    def steps(self) -> int:
        """Control steps of the scenario."""
        return int(self.world.steps)

    def close(self) -> None:
        """Nothing to release."""
