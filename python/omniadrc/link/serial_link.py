"""The serial link to the board: any pyserial port or URL, framed with the core's codec.

``/dev/ttyUSB0``, ``/dev/rfcomm0`` (Bluetooth SPP), ``COM3``, or ``socket://127.0.0.1:PORT``
(the emulator) all open through :func:`serial.serial_for_url`. Received bytes go through the
native :class:`omniadrc._native.FrameDecoder` (board → host), which resynchronises at the next
delimiter after any corruption.

A lost port (unplugged adapter, Bluetooth drop, QEMU restarted) is never ignored: the link
records a ``link_lost`` event, keeps trying to reopen the port every ``reconnect_interval``
seconds, and records ``link_restored`` when it is back (the frame decoder is reset then, and a
``0x00`` is sent to close any partial frame on the board's side). While lost, writes are
refused (``write`` returns False) and counted.
"""

from __future__ import annotations

import select
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import serial

from omniadrc import _native
from omniadrc.link.errors import LinkError

# ``hostboard://NAME``: the board's logic in this process (omniadrc.link.protocol_hostboard).
if "omniadrc.link" not in serial.protocol_handler_packages:
    serial.protocol_handler_packages.append("omniadrc.link")


@dataclass
class LinkEvent:
    """Something that happened to the link (``kind``: ``opened``, ``link_lost``,
    ``link_restored``, ``closed``), at host monotonic time ``t`` (s)."""

    t: float
    kind: str
    detail: str = ""


@dataclass
class Received:
    """A decoded board message (or error record) with its host receive time (monotonic, s)."""

    t: float
    message: dict[str, Any]


@dataclass
class LinkStats:
    """Byte and frame counts of the link since it was created."""

    bytes_sent: int = 0
    bytes_received: int = 0
    frames_written: int = 0
    writes_refused: int = 0
    messages: int = 0
    errors: int = 0
    reconnects: int = 0
    error_kinds: dict[str, int] = field(default_factory=dict)


class SerialLink:
    """A framed, reconnecting serial link.

    Parameters
    ----------
    url:
        Device path or pyserial URL.
    baudrate:
        Baud rate (ignored by ``socket://``).
    on_event:
        Called with each :class:`LinkEvent` as it happens (the session logs and shows them).
    reconnect_interval:
        Seconds between attempts to reopen a lost port.
    clock:
        Monotonic clock used for receive times and events.
    """

    def __init__(
        self,
        url: str,
        baudrate: int = 115200,
        on_event: Callable[[LinkEvent], None] | None = None,
        reconnect_interval: float = 0.5,
        clock: Callable[[], float] = time.monotonic,
        key: bytes | None = None,
    ) -> None:
        if baudrate <= 0:
            raise ValueError(f"baud rate must be > 0, got {baudrate}")
        self.url = url
        self.baudrate = baudrate
        self.on_event = on_event
        self.reconnect_interval = reconnect_interval
        self.clock = clock
        self.decoder = _native.FrameDecoder("board")
        #: Signs every frame sent (the core's link authentication; ``key`` None: the public
        #: all-zero key of a board without one). Takes the board's ``SessionReply``.
        self.auth = _native.LinkAuth(key)
        self.stats = LinkStats()
        self.events: list[LinkEvent] = []
        self._port: Any = None
        self._lost_since: float | None = None
        self._last_attempt = 0.0
        self._closed = False

    # -- opening and closing ---------------------------------------------------------------

    def _open_port(self) -> Any:
        port = serial.serial_for_url(
            self.url, baudrate=self.baudrate, timeout=0, write_timeout=2.0, do_not_open=True
        )
        port.open()
        sock = getattr(port, "_socket", None)
        if sock is not None:
            # Frames are small and latency-bound: no Nagle delay on TCP (the emulator).
            import socket

            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return port

    def open(self) -> SerialLink:
        """Opens the port; :class:`LinkError` if it cannot be opened now."""
        try:
            self._port = self._open_port()
        except (serial.SerialException, OSError, ValueError) as exc:
            raise LinkError(f"cannot open {self.url}: {exc}") from None
        self._closed = False
        self._event("opened", self.url)
        self._write_raw(b"\x00")
        return self

    def close(self) -> None:
        """Closes the port (idempotent). A TCP port (the emulator) is closed gracefully: the
        last frames written are followed by the end of the stream, and what the peer still
        sends is read (≤ 0.2 s) before the socket closes. Closing a socket with unread data
        resets the connection, and the peer may then lose the frames written last (the
        ``disarm`` of a second Ctrl-C)."""
        sock = getattr(self._port, "_socket", None)
        if sock is not None:
            _close_gracefully(sock)
        if self._port is not None:
            try:
                self._port.close()
            except (serial.SerialException, OSError):
                pass
            self._port = None
        if not self._closed:
            self._closed = True
            self._event("closed", self.url)

    def __enter__(self) -> SerialLink:
        return self.open() if self._port is None else self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def connected(self) -> bool:
        """True while the port is open and not lost."""
        return self._port is not None and self._lost_since is None

    @property
    def lost_for(self) -> float:
        """Seconds since the port was lost (0 while connected)."""
        if self._lost_since is None:
            return 0.0
        return self.clock() - self._lost_since

    def _event(self, kind: str, detail: str = "") -> None:
        ev = LinkEvent(self.clock(), kind, detail)
        self.events.append(ev)
        if self.on_event is not None:
            self.on_event(ev)

    def _lose(self, exc: BaseException) -> None:
        if self._lost_since is None:
            self._lost_since = self.clock()
            self._event("link_lost", f"{type(exc).__name__}: {exc}")
        if self._port is not None:
            try:
                self._port.close()
            except (serial.SerialException, OSError):
                pass
            self._port = None
        self.decoder.reset()

    def _try_reconnect(self) -> bool:
        if self._closed or self._lost_since is None:
            return self.connected
        now = self.clock()
        if now - self._last_attempt < self.reconnect_interval:
            return False
        self._last_attempt = now
        try:
            self._port = self._open_port()
        except (serial.SerialException, OSError, ValueError):
            self._port = None
            return False
        lost = now - self._lost_since
        self._lost_since = None
        self.stats.reconnects += 1
        self._event("link_restored", f"after {lost:.2f} s")
        self._write_raw(b"\x00")
        return True

    # -- writing ---------------------------------------------------------------------------

    def _write_raw(self, data: bytes) -> bool:
        if self._port is None:
            return False
        try:
            self._port.write(data)
        except (serial.SerialException, OSError) as exc:
            self._lose(exc)
            return False
        self.stats.bytes_sent += len(data)
        return True

    def write(self, data: bytes, frames: int = 1) -> bool:
        """Writes ``data`` (``frames`` frames, for the counters). False when the link is lost
        (the data is not sent, and counted as refused)."""
        if not data:
            return True
        if not self.connected and not self._try_reconnect():
            self.stats.writes_refused += frames
            return False
        ok = self._write_raw(data)
        if ok:
            self.stats.frames_written += frames
        else:
            self.stats.writes_refused += frames
        return ok

    def sign(self, message: dict[str, Any]) -> bytes:
        """A host message as a frame signed by :attr:`auth` (its next counter): encode each
        frame sent, a retry too, once (the board refuses a counter it has seen)."""
        return bytes(self.auth.encode(message))

    def send(self, message: dict[str, Any]) -> bool:
        """Encodes a host message with the native codec, signed, and writes its frame."""
        return self.write(self.sign(message))

    # -- reading ---------------------------------------------------------------------------

    def _wait_readable(self, timeout: float) -> None:
        if timeout <= 0 or self._port is None:
            return
        try:
            fd = self._port.fileno()
        except (AttributeError, OSError, ValueError, NotImplementedError):
            fd = None
        if fd is None:
            time.sleep(min(timeout, 0.001))
            return
        try:
            select.select([fd], [], [], timeout)
        except (OSError, ValueError):
            time.sleep(min(timeout, 0.001))

    def _read_available(self) -> bytes:
        if self._port is None:
            return b""
        try:
            data = self._port.read(4096)
        except (serial.SerialException, OSError) as exc:
            self._lose(exc)
            return b""
        self.stats.bytes_received += len(data)
        return data

    def poll(self, timeout: float = 0.0) -> list[Received]:
        """Messages received within ``timeout`` seconds (returns as soon as one frame or more
        arrived; an empty list on timeout). Error records (``{"type": "error", …}``) are
        returned too and counted in :attr:`stats`."""
        deadline = self.clock() + max(timeout, 0.0)
        out: list[Received] = []
        while True:
            if not self.connected:
                self._try_reconnect()
                if not self.connected:
                    left = deadline - self.clock()
                    if left <= 0:
                        return out
                    time.sleep(min(left, 0.01))
                    continue
            data = self._read_available()
            if data:
                now = self.clock()
                for message in self.decoder.feed(data):
                    if message["type"] == "error":
                        self.stats.errors += 1
                        kind = message["error"]
                        self.stats.error_kinds[kind] = self.stats.error_kinds.get(kind, 0) + 1
                    else:
                        self.stats.messages += 1
                    out.append(Received(now, message))
                if out:
                    return out
                continue
            left = deadline - self.clock()
            if left <= 0:
                return out
            self._wait_readable(min(left, 0.05))


def _close_gracefully(sock: Any, timeout: float = 0.2, quiet: float = 0.02) -> None:
    """Half-closes ``sock`` (FIN after the data written) and reads until the peer closes too,
    sends nothing for ``quiet`` s, or ``timeout`` s passed."""
    import socket

    try:
        sock.shutdown(socket.SHUT_WR)
    except OSError:
        return
    deadline = time.monotonic() + timeout
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            return
        try:
            ready, _, _ = select.select([sock], [], [], min(left, quiet))
            if not ready or not sock.recv(65536):
                return
        except (OSError, ValueError):
            return
