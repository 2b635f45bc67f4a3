"""The port ``hostboard://NAME``: the board's decision logic running in this process.

pyserial's URL handler for the scheme ``hostboard`` (``serial.serial_for_url``; the package
``omniadrc.link`` is on ``serial.protocol_handler_packages`` once :mod:`omniadrc.link.serial_link`
is imported). Behind it is :class:`omniadrc._native.HostBoard`: the supervisor of the core
crate, the same code the firmware runs (arming, the safety rules, the pose gate, the time grid,
the controller), with motors kept in memory. No chip, no emulator: a session with it starts at
once and runs as fast as the host, which makes it the quick way to try ``omniadrc stream`` and
the board used by the host session's fast tests. Timing and instruction counts are the host's,
not the chip's (use ``omniadrc emulate`` for those).

- ``NAME`` names the board within this process (default ``board``): opening the same URL again
  (a second session, a reconnect) finds the same board, as a serial port finds the same chip.
  :func:`board` returns it (to look at its motors in a test); :func:`reboot` gives it a fresh
  state and a new boot nonce, as a power cycle would.
- Its clock is this process's monotonic clock (µs since the board was made): a host that stops
  talking is zeroed and disarmed at 50 / 150 ms in a real-time session, as by a board timer.
  In a virtual-time (lockstep) session the host's frames carry the time, as in the emulator.
- Reads never block (pyserial timeout 0, what :class:`~omniadrc.link.serial_link.SerialLink`
  uses): each read runs one pass of the board's main loop at the current time.
"""

from __future__ import annotations

import os
import time
import urllib.parse
from typing import Any

from serial.serialutil import PortNotOpenError, SerialBase, SerialException, to_bytes

from omniadrc import _native

_BOARDS: dict[str, _BoardState] = {}


class _BoardState:
    """One in-process board and its clock."""

    def __init__(self) -> None:
        self.t0 = time.monotonic()
        self.native = _native.HostBoard(int.from_bytes(os.urandom(8), "little"))

    def now_us(self) -> int:
        return max(self.native.now_us, round((time.monotonic() - self.t0) * 1e6))


def _name_of(url: str) -> str:
    parts = urllib.parse.urlsplit(url)
    if parts.scheme != "hostboard":
        raise SerialException(f"expected hostboard://NAME, got {url!r}")
    if parts.query or parts.path not in ("", "/"):
        raise SerialException(f"{url}: a hostboard URL is hostboard://NAME and nothing more")
    return parts.netloc or "board"


def board(url_or_name: str = "board") -> Any:
    """The :class:`omniadrc._native.HostBoard` behind ``hostboard://NAME`` (made on first use)."""
    name = _name_of(url_or_name) if "://" in url_or_name else url_or_name
    state = _BOARDS.get(name)
    if state is None:
        state = _BOARDS[name] = _BoardState()
    return state.native


def reboot(url_or_name: str = "board") -> None:
    """Power-cycles the board: a fresh state (disarmed, no session) and a new boot nonce."""
    name = _name_of(url_or_name) if "://" in url_or_name else url_or_name
    _BOARDS[name] = _BoardState()


class Serial(SerialBase):
    """pyserial port object of ``hostboard://NAME`` (see the module documentation)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self._state: _BoardState | None = None
        self._rx = bytearray()
        super().__init__(*args, **kwargs)

    def open(self) -> None:
        if self.is_open:
            raise SerialException("Port is already open.")
        if self._port is None:
            raise SerialException("Port must be configured before it can be used.")
        name = _name_of(self.port)
        board(name)
        self._state = _BOARDS[name]
        self._rx.clear()
        self.is_open = True

    def close(self) -> None:
        self.is_open = False
        self._state = None
        super().close()

    def _reconfigure_port(self) -> None:
        """Baud rate and framing mean nothing in process: the bytes arrive at once."""

    def _pump(self) -> None:
        if self._state is None:
            raise PortNotOpenError()
        self._state.native.update(self._state.now_us())
        self._rx += self._state.native.take_output()

    @property
    def in_waiting(self) -> int:
        if not self.is_open:
            raise PortNotOpenError()
        self._pump()
        return len(self._rx)

    def read(self, size: int = 1) -> bytes:
        if not self.is_open:
            raise PortNotOpenError()
        self._pump()
        data = bytes(self._rx[:size])
        del self._rx[:size]
        return data

    def write(self, data: Any) -> int:
        if not self.is_open or self._state is None:
            raise PortNotOpenError()
        data = to_bytes(data)
        self._state.native.receive(data, self._state.now_us())
        self._rx += self._state.native.take_output()
        return len(data)

    def reset_input_buffer(self) -> None:
        self._rx.clear()

    def reset_output_buffer(self) -> None:
        """Written bytes reach the board at once: nothing is ever waiting."""

    def flush(self) -> None:
        """Written bytes reach the board at once."""
