"""Fault injection on the link, both ways: a tool for testing a link, and the basis of the
link tests.

A fault specification is a comma-separated list of ``name=value`` items (``--faults SPEC``).
On what the host sends:

- ``flip=R``: every byte sent has one random bit flipped with probability ``R``;
- ``drop=P``: each frame is not sent with probability ``P``;
- ``duplicate=P`` (alias ``dup``): each frame is sent twice with probability ``P``;
- ``reorder=P``: each frame is held back and sent after the next one with probability ``P``;
- ``garbage=P[:N]``: before each frame, with probability ``P``, a burst of 1 … ``N`` random
  bytes (default ``N`` = 16); the burst has no delimiter of its own, so it also spoils the
  frame it runs into, as radio noise does;
- ``truncate=P``: each frame is cut at a random byte with probability ``P`` (its delimiter is
  kept, so the receiver sees a short frame);
- ``nan=P``: each valid pose gets one of x, y, ψ set to NaN with probability ``P``;
  ``inf=P`` the same with ±∞, ``range=P`` with a value outside the board's limits (±1e4);
- ``blackout=D@T``: no pose and no command is sent for ``D`` seconds from ``T`` seconds after
  the start of the trajectory (may be repeated); the session's time-only frames (heartbeats
  carrying its clock, which the emulated board's safety clock follows) still pass, so the
  board sees the time of the blackout go by;
- ``occlude=D@T``: poses are marked invalid (occluded subject) for ``D`` s from ``T`` s (may
  be repeated);
- ``seed=N``: seed of the injector's random generator (default 0).

On what the board sends (its telemetry, safety reports, acknowledgements, echoes), applied
to the decoded frames as the host receives them, before the session sees them:

- ``rx-drop=P``: each frame from the board is lost with probability ``P``;
- ``rx-blackout=D@T``: nothing from the board arrives for ``D`` s from ``T`` s (may be
  repeated); with ``blackout`` on the same window it is a whole-link outage, in which the
  board's safety reports are lost too and the host measures the board's reaction from the
  first answers after it (``"measured_by": "pose_reply"``, an upper bound);
- ``rx-delay=S``: every frame from the board arrives ``S`` seconds late (0 … 1 s), for the
  whole session: a slow return path (a USB-serial adapter's latency timer, a Bluetooth
  bridge's buffering). The board's safety rules do not see it (they watch what the host
  sends); the host must keep the link alive while an acknowledgement is on its way.

Probabilities are in [0, 1]. Faults other than ``rx-delay`` act only while the trajectory
runs (from the start acknowledgement to the end of the duration), so that configuring,
arming and the final stop go through; times ``T`` are relative to the trajectory's start.
Faults on what the board sends need a live source: in lockstep the simulated robot is driven
by the board's answers, so losing one would change the plant, not just the link. Injected
faults are counted in :class:`FaultCounters`; the board's own counters say how many frames
it rejected.

Every frame the injector lets through, corrupted or not, is also fed to a *shadow* decoder,
the core's own frame decoder for host messages (:class:`omniadrc._native.FrameDecoder`), so
the host knows exactly which messages the board's decoder will accept: the same Rust code
runs on both sides.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from omniadrc.link.serial_link import Received

#: Value put in a pose field by ``range=P`` (beyond the board's 100 m / 1000 rad limits).
OUT_OF_RANGE_VALUE = 1.0e4
#: Longest ``rx-delay``, s: beyond it every acknowledgement would need several tries.
MAX_RX_DELAY_S = 1.0


@dataclass(frozen=True)
class Window:
    """A time window ``[start, start + duration)`` in seconds after the trajectory's start."""

    duration: float
    start: float

    @property
    def end(self) -> float:
        """End of the window, s."""
        return self.start + self.duration

    def contains(self, t: float) -> bool:
        """True when ``t`` (s) is inside the window."""
        return self.start <= t < self.end


@dataclass(frozen=True)
class FaultSpec:
    """A parsed fault specification (see the module documentation for the meaning)."""

    flip: float = 0.0
    drop: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    garbage: float = 0.0
    garbage_len: int = 16
    truncate: float = 0.0
    nan: float = 0.0
    inf: float = 0.0
    out_of_range: float = 0.0
    blackouts: tuple[Window, ...] = ()
    occlusions: tuple[Window, ...] = ()
    #: Board → host: loss probability, outage windows, delay (s).
    rx_drop: float = 0.0
    rx_blackouts: tuple[Window, ...] = ()
    rx_delay: float = 0.0
    seed: int = 0
    text: str = ""

    @property
    def active(self) -> bool:
        """True when the specification injects anything."""
        return any(
            (
                self.flip, self.drop, self.duplicate, self.reorder, self.garbage,
                self.truncate, self.nan, self.inf, self.out_of_range,
                self.blackouts, self.occlusions, self.receive_side,
            )
        )

    @property
    def receive_side(self) -> bool:
        """True when it acts on what the board sends (``rx-…``)."""
        return bool(self.rx_drop or self.rx_blackouts or self.rx_delay)

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form (for the log header)."""
        d = dataclasses.asdict(self)
        for key in ("blackouts", "occlusions", "rx_blackouts"):
            d[key] = [dataclasses.asdict(w) for w in getattr(self, key)]
        return d


_PROBABILITIES = {
    "flip": "flip",
    "drop": "drop",
    "duplicate": "duplicate",
    "dup": "duplicate",
    "reorder": "reorder",
    "truncate": "truncate",
    "nan": "nan",
    "inf": "inf",
    "range": "out_of_range",
    "rx-drop": "rx_drop",
}
_WINDOWS = {"blackout": "blackouts", "occlude": "occlusions", "rx-blackout": "rx_blackouts"}
_NAMES = sorted({*_PROBABILITIES, *_WINDOWS, "garbage", "rx-delay", "seed"})


def _number(name: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"faults: {name}={text!r}: not a number") from None
    if not math.isfinite(value):
        raise ValueError(f"faults: {name}={text!r}: must be finite")
    return value


def _probability(name: str, text: str) -> float:
    value = _number(name, text)
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"faults: {name}={text}: a probability must be in [0, 1]")
    return value


def _window(name: str, text: str) -> Window:
    duration_text, sep, start_text = text.partition("@")
    if not sep:
        raise ValueError(
            f"faults: {name}={text!r}: expected DURATION@START in seconds, e.g. {name}=2.0@10"
        )
    duration = _number(name, duration_text)
    start = _number(name, start_text)
    if duration <= 0.0:
        raise ValueError(f"faults: {name}={text}: the duration must be > 0 s")
    if start < 0.0:
        raise ValueError(f"faults: {name}={text}: the start must be >= 0 s")
    return Window(duration=duration, start=start)


def parse_faults(text: str) -> FaultSpec:
    """Parses a fault specification; ``ValueError`` naming the bad item otherwise.

    An empty string gives the specification that injects nothing.
    """
    values: dict[str, Any] = {}
    windows: dict[str, list[Window]] = {name: [] for name in _WINDOWS}
    seen: set[str] = set()
    for raw in text.split(","):
        item = raw.strip()
        if not item:
            continue
        name, sep, value = item.partition("=")
        name = name.strip().lower()
        value = value.strip()
        if not sep or not value:
            raise ValueError(f"faults: {item!r}: expected NAME=VALUE")
        if name not in _NAMES:
            raise ValueError(f"faults: unknown fault {name!r} (known: {', '.join(_NAMES)})")
        if name in _WINDOWS:
            windows[name].append(_window(name, value))
            continue
        key = _PROBABILITIES.get(name, name)
        if key in seen:
            raise ValueError(f"faults: {name} given twice")
        seen.add(key)
        if name == "seed":
            try:
                seed = int(value)
            except ValueError:
                raise ValueError(f"faults: seed={value!r}: not an integer") from None
            if seed < 0:
                raise ValueError(f"faults: seed={value}: must be >= 0")
            values["seed"] = seed
        elif name == "rx-delay":
            delay = _number(name, value)
            if not 0.0 <= delay <= MAX_RX_DELAY_S:
                raise ValueError(
                    f"faults: rx-delay={value}: the delay must be in 0 … {MAX_RX_DELAY_S:g} s"
                )
            values["rx_delay"] = delay
        elif name == "garbage":
            p_text, _, n_text = value.partition(":")
            values["garbage"] = _probability(name, p_text)
            if n_text:
                try:
                    n = int(n_text)
                except ValueError:
                    raise ValueError(
                        f"faults: garbage={value!r}: burst length not an integer"
                    ) from None
                if not 1 <= n <= 1024:
                    raise ValueError(f"faults: garbage={value}: burst length must be in 1..1024")
                values["garbage_len"] = n
        else:
            values[key] = _probability(name, value)
    for label, found in windows.items():
        ordered = sorted(found, key=lambda w: w.start)
        for a, b in zip(ordered, ordered[1:], strict=False):
            if b.start < a.end:
                raise ValueError(
                    f"faults: {label} windows overlap ({a.duration}@{a.start} and "
                    f"{b.duration}@{b.start})"
                )
        values[_WINDOWS[label]] = tuple(ordered)
    return FaultSpec(**values, text=text.strip())


def check_receive_side(spec: FaultSpec, lockstep: bool) -> None:
    """``ValueError`` when faults on what the board sends are asked of a lockstep session."""
    if spec.receive_side and lockstep:
        raise ValueError(
            f"faults [{spec.text}]: rx-drop, rx-blackout and rx-delay need a live source "
            "(--source mocap, vicon, or replay at --replay-speed > 0): in lockstep the "
            "simulated robot moves by the board's answers, so losing or delaying them would "
            "change the robot, not just the link"
        )


@dataclass
class FaultCounters:
    """What the injector did. ``corrupted`` counts frames altered so that they must not
    decode (bit flips, truncation, and frames hit by a garbage burst)."""

    frames: int = 0
    sent: int = 0
    corrupted: int = 0
    flipped_bits: int = 0
    dropped: int = 0
    duplicated: int = 0
    reordered: int = 0
    garbage_bursts: int = 0
    truncated: int = 0
    bad_poses: int = 0
    occluded_poses: int = 0
    blackout_frames: int = 0
    #: Board → host: frames received from the link while the faults act, lost
    #: (``rx-drop``), lost in an ``rx-blackout``, and held back by ``rx-delay`` (this one
    #: over the whole session).
    rx_frames: int = 0
    rx_dropped: int = 0
    rx_blackout_frames: int = 0
    rx_delayed: int = 0

    def to_dict(self) -> dict[str, int]:
        """Plain dict of the counters."""
        return dataclasses.asdict(self)


@dataclass
class Outgoing:
    """What the injector emits for one frame handed to it."""

    chunks: list[bytes] = field(default_factory=list)
    tags: list[str] = field(default_factory=list)

    @property
    def data(self) -> bytes:
        """All chunks concatenated (what goes on the wire now)."""
        return b"".join(self.chunks)


class FaultInjector:
    """Applies a :class:`FaultSpec` to frames and poses (deterministic for a seed).

    ``mutate_pose`` acts on the pose message before it is encoded (NaN, ∞, out of range,
    occlusion); ``process`` on the encoded frame (flips, drops, duplicates, reordering,
    garbage, truncation, blackouts). ``enabled`` switches everything off (outside the
    trajectory).
    """

    def __init__(self, spec: FaultSpec) -> None:
        self.spec = spec
        self.rng = np.random.default_rng(spec.seed)
        self.counters = FaultCounters()
        self.enabled = False
        self._held: bytes | None = None
        # The board → host faults draw from a generator of their own, so that adding them
        # leaves the host → board faults of a seed as they were.
        self._rx_rng = np.random.default_rng([spec.seed, 1])
        self._rx_held: deque[Received] = deque()

    def in_blackout(self, t: float) -> bool:
        """True when ``t`` (s after the trajectory's start) is inside a blackout."""
        return self.enabled and any(w.contains(t) for w in self.spec.blackouts)

    def blackout_at(self, t: float) -> Window | None:
        """The blackout window containing ``t``, if any."""
        for w in self.spec.blackouts:
            if w.contains(t):
                return w
        return None

    def mutate_pose(self, pose: dict[str, Any], t: float) -> tuple[dict[str, Any], list[str]]:
        """A copy of the ``pose`` message with the pose faults applied at time ``t``."""
        if not self.enabled:
            return pose, []
        out = dict(pose)
        tags: list[str] = []
        if any(w.contains(t) for w in self.spec.occlusions) and out["valid"]:
            out["valid"] = False
            tags.append("occluded")
            self.counters.occluded_poses += 1
        if out["valid"]:
            for prob, tag in (
                (self.spec.nan, "nan"),
                (self.spec.inf, "inf"),
                (self.spec.out_of_range, "range"),
            ):
                if prob > 0.0 and self.rng.random() < prob:
                    key = ("x", "y", "psi")[int(self.rng.integers(3))]
                    sign = 1.0 if self.rng.random() < 0.5 else -1.0
                    out[key] = {
                        "nan": math.nan,
                        "inf": sign * math.inf,
                        "range": sign * OUT_OF_RANGE_VALUE,
                    }[tag]
                    tags.append(f"{tag}:{key}")
                    self.counters.bad_poses += 1
                    break
        return out, tags

    def _flip(self, frame: bytes) -> tuple[bytes, int]:
        if self.spec.flip <= 0.0:
            return frame, 0
        hits = np.flatnonzero(self.rng.random(len(frame)) < self.spec.flip)
        if hits.size == 0:
            return frame, 0
        data = bytearray(frame)
        for i in hits:
            data[int(i)] ^= 1 << int(self.rng.integers(8))
        return bytes(data), int(hits.size)

    def process(self, frame: bytes, t: float) -> Outgoing:
        """The bytes to send now for ``frame`` at time ``t`` (s after the start)."""
        out = Outgoing()
        if not self.enabled:
            out.chunks.append(frame)
            return out
        c = self.counters
        c.frames += 1
        s = self.spec
        if self.in_blackout(t):
            c.blackout_frames += 1
            out.tags.append("blackout")
            return out
        if s.drop > 0.0 and self.rng.random() < s.drop:
            c.dropped += 1
            out.tags.append("dropped")
            return out
        corrupted = False
        if s.garbage > 0.0 and self.rng.random() < s.garbage:
            n = int(self.rng.integers(1, s.garbage_len + 1))
            burst = self.rng.integers(0, 256, size=n, dtype=np.uint8).tobytes()
            out.chunks.append(burst)
            c.garbage_bursts += 1
            out.tags.append(f"garbage:{n}")
            corrupted = True
        if s.truncate > 0.0 and len(frame) > 2 and self.rng.random() < s.truncate:
            cut = int(self.rng.integers(1, len(frame) - 1))
            frame = frame[:cut] + b"\x00"
            c.truncated += 1
            out.tags.append(f"truncated:{cut}")
            corrupted = True
        frame, flips = self._flip(frame)
        if flips:
            c.flipped_bits += flips
            out.tags.append(f"flipped:{flips}")
            corrupted = True
        if corrupted:
            c.corrupted += 1
        copies = [frame]
        if s.duplicate > 0.0 and self.rng.random() < s.duplicate:
            copies.append(frame)
            c.duplicated += 1
            out.tags.append("duplicated")
        if self._held is not None:
            # The frame held back by the previous reorder goes after this one.
            copies.append(self._held)
            self._held = None
        elif s.reorder > 0.0 and self.rng.random() < s.reorder:
            self._held = copies.pop(0)
            c.reordered += 1
            out.tags.append("reordered")
        out.chunks.extend(copies)
        c.sent += len(copies)
        return out

    def receive(self, items: list[Received], t: float, now: float) -> list[Received]:
        """What the host gets now of the board's frames ``items`` (just read from the link at
        host time ``now``, monotonic s; ``t`` s after the trajectory's start): without those
        lost to ``rx-drop`` and ``rx-blackout``, and with ``rx-delay`` those due by ``now``
        (their receive time moved to when they are delivered), in the order they came."""
        s = self.spec
        c = self.counters
        kept: list[Received] = []
        for r in items:
            if self.enabled:
                c.rx_frames += 1
                if any(w.contains(t) for w in s.rx_blackouts):
                    c.rx_blackout_frames += 1
                    continue
                if s.rx_drop > 0.0 and self._rx_rng.random() < s.rx_drop:
                    c.rx_dropped += 1
                    continue
            kept.append(r)
        if s.rx_delay <= 0.0:
            return kept
        for r in kept:
            self._rx_held.append(Received(r.t + s.rx_delay, r.message))
            c.rx_delayed += 1
        return self.release(now)

    def release(self, now: float) -> list[Received]:
        """The delayed frames due by ``now`` (host monotonic s), oldest first."""
        out: list[Received] = []
        while self._rx_held and self._rx_held[0].t <= now:
            out.append(self._rx_held.popleft())
        return out

    def next_release(self) -> float | None:
        """When the next delayed frame is due (host monotonic s), or None."""
        return self._rx_held[0].t if self._rx_held else None

    def flush(self) -> bytes:
        """A frame still held back by a reorder (sent when faults end), or b""."""
        held, self._held = self._held, None
        if held is None:
            return b""
        self.counters.sent += 1
        return held


def describe(counters: FaultCounters, spec: FaultSpec) -> str:
    """One line saying what was injected."""
    parts = [f"{k}={v}" for k, v in counters.to_dict().items() if v]
    return f"faults [{spec.text}]: " + (", ".join(parts) if parts else "none injected")


def windows_text(windows: Iterable[Window]) -> str:
    """``D@T`` items, comma-separated."""
    return ",".join(f"{w.duration:g}@{w.start:g}" for w in windows)
