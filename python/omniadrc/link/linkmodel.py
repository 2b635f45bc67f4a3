"""The emulated link as slow as the real one: a bridge between the host and QEMU's serial port.

QEMU's UART has no baud rate: a byte written to the emulated USART's data register reaches
the TCP socket at once, so on the emulator telemetry at every step "fits" whatever its size.
A real link does not: the board's UART sends one 8N1 byte per ``10 / baud`` s, and an ESP32
Bluetooth SPP bridge adds latency and, now and then, a stall. :class:`LinkBridge` sits
between the host and QEMU's TCP serial port and gives the emulated link those properties, in
each direction (the figures and why: ``docs/link.md``):

* **UART pacing** (models ``uart`` and ``bluetooth``): bytes cross the board's UART at
  ``baud / 10`` bytes per second, in order, in both directions.
* **The board's transmit ring** (board → host): the firmware queues each frame whole into a
  1 KiB ring that its UART drains at the baud rate, and drops a frame that does not fit
  (``tx_dropped``). QEMU's UART takes every byte at once, so the emulated firmware's ring never
  fills; the bridge keeps the same ring in front of its paced UART instead and drops (and
  counts, :attr:`BridgeStats.tx_dropped`) the frames the real board would drop.
* **Bluetooth** (model ``bluetooth``): a one-way latency of :attr:`LinkModel.latency_ms` plus a
  jitter redrawn every :attr:`LinkModel.jitter_slot_ms` (exponential, mean
  :attr:`LinkModel.jitter_ms`), and a stall (nothing crosses the air, either way) of
  :attr:`LinkModel.stall_ms` when the link leaves sniff mode: at the first byte after
  :attr:`LinkModel.sniff_idle_s` of silence. Optional stalls in the middle of traffic
  (:attr:`LinkModel.stall_interval_s`). Bytes never overtake each other. Everything random is
  drawn from generators seeded by :attr:`LinkModel.seed`, so a seed and a traffic pattern give
  the same link every time.

``ideal`` is no bridge at all: the host talks to QEMU's port directly (no baud rate, no
latency), as fast as the emulator answers.

>>> model = LinkModel("bluetooth", baud=115200, seed=1)
>>> bridge = LinkBridge(model, target_port=4551, port=4550).start()  # doctest: +SKIP
"""

from __future__ import annotations

import math
import random
import selectors
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

#: The link models of ``--link-model``.
LINK_MODELS = ("ideal", "uart", "bluetooth")
#: Bits on the wire per byte, 8N1: start bit, 8 data bits, stop bit.
BITS_PER_BYTE = 10
#: The firmware's transmit ring, bytes (``LINK_TX`` in ``firmware/src/board/stm32.rs``).
BOARD_TX_RING = 1024
#: Bytes the board's UART may take at once when the bridge delivers late (its receive FIFO and
#: the time the bridge thread may oversleep): beyond this, the bridge re-paces.
UART_BURST_BYTES = 16
#: Baud rates a board and its bridge support (``--baud``).
SUPPORTED_BAUDS = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600)


@dataclass(frozen=True)
class LinkModel:
    """What the emulated link does (figures: ``docs/link.md``; times in ms unless named).

    ``kind``: ``ideal`` (no bridge), ``uart`` (baud pacing and the board's transmit ring),
    ``bluetooth`` (``uart`` plus an ESP32 SPP bridge's latency, jitter and stalls).
    """

    kind: str = "bluetooth"
    baud: int = 115200
    seed: int = 0
    #: One-way latency of the Bluetooth hop (both directions), ms.
    latency_ms: float = 15.0
    #: Mean of the exponential jitter added to the latency, ms.
    jitter_ms: float = 5.0
    #: The jitter is redrawn every this many ms (a piecewise-constant latency: bytes in one
    #: slot travel together, as in one baseband packet).
    jitter_slot_ms: float = 10.0
    #: Silence (both ways) after which the radio link is in sniff mode, s; the first byte
    #: after it stalls the link for a time in :attr:`stall_ms` (0: never).
    sniff_idle_s: float = 1.0
    #: Shortest and longest stall, ms (uniform).
    stall_ms: tuple[float, float] = (150.0, 400.0)
    #: Mean time between stalls in the middle of traffic (interference), s (exponential
    #: intervals); 0, the default: none.
    stall_interval_s: float = 0.0
    #: The board's transmit ring, bytes.
    tx_ring: int = BOARD_TX_RING

    def __post_init__(self) -> None:
        if self.kind not in LINK_MODELS:
            raise ValueError(
                f"--link-model must be one of {', '.join(LINK_MODELS)}, got {self.kind!r}"
            )
        if self.baud <= 0:
            raise ValueError(f"--baud must be > 0, got {self.baud}")
        lo, hi = self.stall_ms
        if not 0 <= lo <= hi:
            raise ValueError(f"stall_ms must be 0 <= low <= high, got {self.stall_ms}")

    @property
    def bridged(self) -> bool:
        """Whether this model needs a bridge (everything but ``ideal``)."""
        return self.kind != "ideal"

    @property
    def byte_time(self) -> float:
        """Seconds per byte on the UART (8N1)."""
        return BITS_PER_BYTE / self.baud

    def describe(self) -> str:
        """One line for the console."""
        if self.kind == "ideal":
            return "ideal (no baud rate, no latency)"
        text = f"{self.kind}, {self.baud} baud 8N1"
        if self.kind == "bluetooth":
            text += (
                f", latency {self.latency_ms:g} ms + jitter (mean {self.jitter_ms:g} ms), "
                f"stalls of {self.stall_ms[0]:g}-{self.stall_ms[1]:g} ms leaving sniff mode "
                f"(after {self.sniff_idle_s:g} s idle)"
                + (f" and every ~{self.stall_interval_s:g} s" if self.stall_interval_s > 0
                   else "")
                + f", seed {self.seed}"
            )
        return text


class AirTime:
    """The Bluetooth hop of a :class:`LinkModel`: :meth:`arrival` says when a byte handed to
    the radio at ``t`` (s since the start) comes out of the other side. One object serves both
    directions (the radio link is one). Deterministic per seed: the jitter of each slot, the
    lengths of the sniff-exit stalls in turn and the random stall windows come from generators
    seeded by :attr:`LinkModel.seed`; when a sniff-exit stall happens depends on the traffic
    (the first byte after :attr:`LinkModel.sniff_idle_s` of silence either way)."""

    def __init__(self, model: LinkModel) -> None:
        self.model = model
        self._jitter_rng = [random.Random(f"{model.seed}/jitter/{i}") for i in (0, 1)]
        self._jitter: list[list[float]] = [[], []]
        self._sniff_rng = random.Random(f"{model.seed}/sniff")
        self._random_rng = random.Random(f"{model.seed}/stalls")
        self._windows: list[tuple[float, float]] = []  # sniff exits, in the order they happen
        self._random: list[tuple[float, float]] = []  # random stalls, sorted
        self._random_horizon = 0.0
        self._last_activity = -math.inf

    def _jitter_at(self, t: float, stream: int) -> float:
        m = self.model
        if m.jitter_ms <= 0:
            return 0.0
        slot = max(0, int(t / (m.jitter_slot_ms * 1e-3)))
        table = self._jitter[stream]
        while len(table) <= slot:
            table.append(self._jitter_rng[stream].expovariate(1.0 / m.jitter_ms) * 1e-3)
        return table[slot]

    def _extend_random(self, until: float) -> None:
        m = self.model
        if m.stall_interval_s <= 0:
            return
        while self._random_horizon <= until:
            start = self._random_horizon + self._random_rng.expovariate(1.0 / m.stall_interval_s)
            end = start + self._random_rng.uniform(*m.stall_ms) * 1e-3
            self._random.append((start, end))
            self._random_horizon = end

    def stalled_until(self, t: float) -> float:
        """``t``, or the end of the stall that ``t`` falls in."""
        self._extend_random(t)
        moved = True
        while moved:
            moved = False
            for start, end in (*self._windows[-4:], *self._random[-64:]):
                if start <= t < end:
                    t, moved = end, True
        return t

    def send(self, t: float) -> None:
        """A byte is handed to the radio at ``t``: after :attr:`LinkModel.sniff_idle_s` of
        silence the link is in sniff mode, and leaving it stalls the link (both ways)."""
        m = self.model
        if m.sniff_idle_s > 0 and t - self._last_activity > m.sniff_idle_s:
            self._windows.append((t, t + self._sniff_rng.uniform(*m.stall_ms) * 1e-3))
        self._last_activity = max(self._last_activity, t)

    def arrival(self, t: float, stream: int = 0) -> float:
        """When a byte handed to the radio at ``t`` in direction ``stream`` (0: host → board,
        1: board → host) reaches the far side."""
        self.send(t)
        t_out = self.stalled_until(t) + self.model.latency_ms * 1e-3 + self._jitter_at(t, stream)
        return self.stalled_until(t_out)

    def stalls(self, until: float) -> list[tuple[float, float]]:
        """The stall windows ``(start, end)`` (s since the start) that began by ``until``."""
        self._extend_random(until)
        return sorted(w for w in (*self._windows, *self._random) if w[0] <= until)


@dataclass
class BridgeStats:
    """Counters of a bridge since it started (bytes delivered to each side, the frames the
    board's transmit ring dropped, the longest backlog in each direction)."""

    connections: int = 0
    to_board_bytes: int = 0
    to_host_bytes: int = 0
    tx_frames: int = 0
    tx_dropped: int = 0
    max_to_board_backlog: int = 0
    max_to_host_backlog: int = 0
    max_delay_ms: dict[str, float] = field(default_factory=lambda: {"to_board": 0.0,
                                                                     "to_host": 0.0})


class Direction:
    """One direction of the bridge: bytes in at ``put``, out when due (in order). ``air``:
    the radio hop (shared by both directions), None for the ``uart`` model."""

    def __init__(
        self, model: LinkModel, name: str, stream: int, uart_first: bool,
        air: AirTime | None = None,
    ) -> None:
        self.model = model
        self.name = name
        self.stream = stream
        self.air = air
        # host → board: radio, then the board's UART; board → host: UART, then radio.
        self.uart_first = uart_first
        self.uart_free = 0.0  # when the UART has sent everything queued so far
        self.last_due = 0.0
        self.queue: deque[tuple[float, float, bytes]] = deque()  # (due, put time, chunk)
        self.backlog = 0

    def reset(self) -> None:
        self.uart_free = self.last_due = 0.0
        self.queue.clear()
        self.backlog = 0

    def uart_pending(self, t: float) -> int:
        """Bytes still in the UART (not yet on the wire) at ``t``."""
        return max(0, math.ceil((self.uart_free - t) / self.model.byte_time - 1e-9))

    def offer_frame(self, t: float, frame: bytes) -> bool:
        """The board's ``link_write``: queues a whole frame if it fits in the transmit ring
        (what the UART has not sent yet, plus the frame, at most :attr:`LinkModel.tx_ring`
        bytes); False (dropped) otherwise."""
        if self.uart_pending(t) + len(frame) > self.model.tx_ring:
            return False
        self.put(t, frame)
        return True

    def put(self, t: float, data: bytes) -> None:
        """Schedules ``data`` handed in at ``t`` (s since the start); byte-wise due times,
        grouped into chunks that leave together (a chunk per byte time at most)."""
        bt = self.model.byte_time
        start = t
        if not self.uart_first and self.air is not None:
            start = self.air.arrival(t, self.stream)
        first = max(start, self.uart_free)
        self.uart_free = first + len(data) * bt
        # Chunks of up to 16 bytes: fine-grained enough for the pacing (1.4 ms at 115200).
        for i in range(0, len(data), 16):
            piece = data[i : i + 16]
            done = first + (i + len(piece)) * bt
            due = done
            if self.uart_first and self.air is not None:
                due = self.air.arrival(done, self.stream)
            due = max(due, self.last_due)
            self.last_due = due
            self.queue.append((due, t, piece))
        self.backlog += len(data)

    def due(self, t: float) -> tuple[bytes, float, float]:
        """The bytes due by ``t``, removed from the queue; the longest time one of them spent
        in the bridge, s; and how late the last of them leaves (``t`` − its due time, s)."""
        out = bytearray()
        delay = late = 0.0
        while self.queue and self.queue[0][0] <= t:
            due, put, piece = self.queue.popleft()
            out += piece
            delay = max(delay, t - put)
            late = t - due
        self.backlog -= len(out)
        return bytes(out), delay, late

    def next_due(self) -> float | None:
        return self.queue[0][0] if self.queue else None


class LinkBridge:
    """Listens on ``127.0.0.1:port`` (0: a free port) and relays one host connection at a time
    to ``127.0.0.1:target_port`` (QEMU's serial port) through the :class:`LinkModel`, in a
    background thread. A new host connection replaces the previous one (a host that was
    killed), and reconnects to the target; what was in flight is discarded, as a power-cycled
    radio would. :meth:`stop` (or the context manager) ends it."""

    def __init__(
        self, model: LinkModel, target_port: int, port: int = 0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not model.bridged:
            raise ValueError("the ideal link model needs no bridge")
        self.model = model
        self.target_port = target_port
        self.clock = clock
        self.stats = BridgeStats()
        self._listen = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listen.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._listen.bind(("127.0.0.1", port))
        self._listen.listen(4)
        self._listen.setblocking(False)
        self.port = int(self._listen.getsockname()[1])
        self._t0 = clock()
        self.air = AirTime(model) if model.kind == "bluetooth" else None
        self.to_board = Direction(model, "to_board", 0, uart_first=False, air=self.air)
        self.to_host = Direction(model, "to_host", 1, uart_first=True, air=self.air)
        self._host: socket.socket | None = None
        self._board: socket.socket | None = None
        self._frame = bytearray()  # board → host bytes of the frame being received
        self._tokens = float(UART_BURST_BYTES)  # bytes the board's UART may take now
        self._tokens_t = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: str | None = None

    @property
    def url(self) -> str:
        """The pyserial URL of the host side."""
        return f"socket://127.0.0.1:{self.port}"

    def now(self) -> float:
        """Seconds since the bridge was created (the model's time base)."""
        return self.clock() - self._t0

    def start(self) -> LinkBridge:
        """Starts the relay thread."""
        self._thread = threading.Thread(target=self._run, name="omniadrc-link-bridge",
                                        daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stops the relay and closes every socket (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        for s in (self._host, self._board, self._listen):
            if s is not None:
                try:
                    s.close()
                except OSError:
                    pass
        self._host = self._board = None

    def __enter__(self) -> LinkBridge:
        return self.start() if self._thread is None else self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- the relay ---------------------------------------------------------------------------

    def _drop_connection(self, sel: selectors.BaseSelector) -> None:
        for s in (self._host, self._board):
            if s is not None:
                try:
                    sel.unregister(s)
                except (KeyError, ValueError):
                    pass
                try:
                    s.close()
                except OSError:
                    pass
        self._host = self._board = None
        self.to_board.reset()
        self.to_host.reset()
        self._frame.clear()

    def _accept(self, sel: selectors.BaseSelector) -> None:
        try:
            conn, _ = self._listen.accept()
        except (BlockingIOError, OSError):
            return
        self._drop_connection(sel)
        try:
            board = socket.create_connection(("127.0.0.1", self.target_port), timeout=2.0)
        except OSError as exc:
            self.error = f"cannot reach the emulator's port {self.target_port}: {exc}"
            conn.close()
            return
        for s in (conn, board):
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            s.setblocking(False)
        self._host, self._board = conn, board
        sel.register(conn, selectors.EVENT_READ, "host")
        sel.register(board, selectors.EVENT_READ, "board")
        self.stats.connections += 1

    def _from_board(self, t: float, data: bytes) -> None:
        """Board → host: whole frames into the board's transmit ring (dropped when they do not
        fit, as the firmware's ``link_write`` does), drained by the paced UART."""
        d = self.to_host
        for b in data:
            self._frame.append(b)
            if b != 0:
                continue
            frame = bytes(self._frame)
            self._frame.clear()
            if frame == b"\x00":
                d.put(t, frame)
                continue
            self.stats.tx_frames += 1
            if not d.offer_frame(t, frame):
                self.stats.tx_dropped += 1
        self.stats.max_to_host_backlog = max(self.stats.max_to_host_backlog, d.backlog)

    def _send(self, sock: socket.socket | None, d: Direction, t: float) -> int:
        data, delay, late = d.due(t)
        if not data or sock is None:
            return 0
        if d is self.to_board:
            # The board never receives faster than its UART: a bridge thread that woke late
            # (a loaded machine) must not hand it a stretch of paced bytes at once.
            bt = self.model.byte_time
            self._tokens = min(UART_BURST_BYTES, self._tokens + (t - self._tokens_t) / bt)
            self._tokens_t = t
            n = int(self._tokens)
            if n < len(data):
                rest = data[n:]
                d.queue.appendleft((t, t, rest))
                d.backlog += len(rest)
                data = data[:n]
                if not data:
                    return 0
            self._tokens -= len(data)
        self.stats.max_delay_ms[d.name] = max(self.stats.max_delay_ms[d.name], delay * 1e3)
        try:
            sock.setblocking(True)
            sock.sendall(data)
            sock.setblocking(False)
        except OSError:
            return -1
        return len(data)

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self._listen, selectors.EVENT_READ, "listen")
        try:
            while not self._stop.is_set():
                waits = [w for w in (self.to_board.next_due(), self.to_host.next_due())
                         if w is not None]
                timeout = 0.05 if not waits else max(0.0005, min(min(waits) - self.now(), 0.05))
                for key, _ in sel.select(timeout):
                    if key.data == "listen":
                        self._accept(sel)
                        continue
                    sock = key.fileobj
                    assert isinstance(sock, socket.socket)
                    try:
                        data = sock.recv(65536)
                    except BlockingIOError:
                        continue
                    except OSError:
                        data = b""
                    if not data:
                        self._drop_connection(sel)
                        break
                    t = self.now()
                    if key.data == "host":
                        self.to_board.put(t, data)
                        self.stats.max_to_board_backlog = max(
                            self.stats.max_to_board_backlog, self.to_board.backlog
                        )
                    else:
                        self._from_board(t, data)
                t = self.now()
                for sock, d in ((self._board, self.to_board), (self._host, self.to_host)):
                    n = self._send(sock, d, t)
                    if n < 0:
                        self._drop_connection(sel)
                        break
                    if d is self.to_board:
                        self.stats.to_board_bytes += n
                    else:
                        self.stats.to_host_bytes += n
        finally:
            sel.close()


# -- the link budget -------------------------------------------------------------------------

#: Share of the UART's byte rate the regular traffic may use; the rest absorbs what comes
#: unannounced (acknowledgements, safety reports) and the jitter of the pose source, and keeps
#: the board's transmit ring from filling (see ``docs/link.md``). A live source is not a
#: metronome: under load its samples come in bursts, which the margin and the 1 KiB ring
#: absorb.
LINK_UTILISATION = 0.6
#: Share of the UART's byte rate the host's own poses and heartbeats may use.
UPLINK_UTILISATION = 0.9
#: Heartbeat echoes the board may owe per second (the host's heartbeat interval, 50 ms).
ECHOES_PER_S = 20.0


def frame_bytes(kind: str) -> int:
    """Bytes on the wire of one board → host (``telemetry``, ``heartbeat_echo``, ``ack``) or
    host → board (``pose``, ``heartbeat``) frame of the current protocol: body length
    (``MESSAGE_BODY_LEN``) plus the framing measured on an encoded frame (header, CRC, COBS
    overhead, delimiter; the host's frames include whatever authentication they carry)."""
    from omniadrc import _native

    body = int(_native.MESSAGE_BODY_LEN[kind])
    host_kinds = ("pose", "heartbeat")
    probe = {"type": "heartbeat", "seq": 1, "host_time_us": 0}
    framing = len(_native.encode_host(probe)) - int(_native.MESSAGE_BODY_LEN["heartbeat"])
    if kind not in host_kinds:
        try:
            echo = {"type": "heartbeat_echo", "seq": 1, "board_time_us": 0, "state_flags": 0}
            framing = len(_native.encode_board(echo)) - int(
                _native.MESSAGE_BODY_LEN["heartbeat_echo"]
            )
        except (KeyError, ValueError, TypeError):
            pass  # the host frame's framing: an upper bound
    return body + framing + body // 254 + 1


def telemetry_divider_for(baud: int, sample_time: float) -> int:
    """The smallest ``telemetry_divider`` whose board → host traffic (telemetry every n-th
    pose at 1/``sample_time`` Hz, :data:`ECHOES_PER_S` heartbeat echoes) fits in
    :data:`LINK_UTILISATION` of the UART's ``baud / 10`` bytes per second, so that the board
    never has to drop a frame (telemetry, acknowledgement or safety report). ``ValueError``
    naming the figures when the host's own poses and heartbeats do not fit in
    :data:`UPLINK_UTILISATION` of it: no divider helps then, a faster baud rate does."""
    if baud <= 0:
        raise ValueError(f"--baud must be > 0, got {baud}")
    capacity = baud / BITS_PER_BYTE
    budget = LINK_UTILISATION * capacity
    rate = 1.0 / sample_time
    up = rate * frame_bytes("pose") + ECHOES_PER_S * frame_bytes("heartbeat")
    # Host → board nothing is dropped (the bridge's and the host's buffers are large), but
    # at more than the UART's rate the poses would queue up without end.
    if up > UPLINK_UTILISATION * capacity:
        raise ValueError(
            f"at {baud} baud the poses alone need {up:.0f} B/s of the link's {capacity:.0f} B/s "
            f"({rate:g} Hz of {frame_bytes('pose')}-byte frames): use a faster --baud "
            f"(the board's OMNIADRC_LINK_BAUD and the bridge's)"
        )
    echoes = ECHOES_PER_S * frame_bytes("heartbeat_echo")
    telemetry = rate * frame_bytes("telemetry")
    if echoes >= budget:
        raise ValueError(f"at {baud} baud the heartbeat echoes alone fill the link")
    return max(1, math.ceil(telemetry / (budget - echoes) - 1e-9))


def hold_pose_interval(baud: int, sample_time: float) -> float:
    """Seconds between poses that the board answers one by one (the pre-roll, the poses that
    keep the link alive while a command waits for its ack): the smallest multiple of
    ``sample_time`` at which a telemetry frame per pose takes at most
    :data:`LINK_UTILISATION` of the UART (20 ms at 115200 baud and 200 Hz; ``sample_time``
    from 460800 baud on), below the board's 48 ms link-silence threshold down to 57600 baud."""
    if baud <= 0:
        raise ValueError(f"--baud must be > 0, got {baud}")
    per_answer = frame_bytes("telemetry") * BITS_PER_BYTE / (LINK_UTILISATION * baud)
    return sample_time * max(1, math.ceil(per_answer / sample_time - 1e-9))
