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
- ``hostboard://NAME?key=FILE`` puts a key file (``omniadrc keygen``; an insecure marker too)
  into the board's key sector, as flashing it into a Discovery does; the host then needs
  ``--key FILE``. Without it the board has no key and refuses to arm, as an erased sector
  does. A URL naming another key than the board has reboots it with that key.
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
    """One in-process board, its key sector and its clock."""

    def __init__(self, key: bytes | None = None) -> None:
        self.t0 = time.monotonic()
        self.key = key
        self.native = _native.HostBoard(int.from_bytes(os.urandom(8), "little"), key)

    def now_us(self) -> int:
        return max(self.native.now_us, round((time.monotonic() - self.t0) * 1e6))


def _parse(url: str) -> tuple[str, bytes | None]:
    """(board name, key-sector bytes or None) of ``hostboard://NAME[?key=FILE]``."""
    parts = urllib.parse.urlsplit(url)
    if parts.scheme != "hostboard":
        raise SerialException(f"expected hostboard://NAME[?key=FILE], got {url!r}")
    if parts.path not in ("", "/"):
        raise SerialException(f"{url}: a hostboard URL is hostboard://NAME[?key=FILE]")
    query = urllib.parse.parse_qs(parts.query, keep_blank_values=True)
    unknown = sorted(set(query) - {"key"})
    if unknown:
        raise SerialException(f"{url}: unknown option {unknown[0]!r} (only key=FILE)")
    key = None
    if "key" in query:
        from omniadrc.link.keys import KeyFileError, load_board_key

        try:
            key = load_board_key(query["key"][-1])
        except KeyFileError as exc:
            raise SerialException(str(exc)) from None
    return parts.netloc or "board", key


def _state(url_or_name: str) -> _BoardState:
    if "://" in url_or_name:
        name, key = _parse(url_or_name)
    else:
        name, key = url_or_name, None
    state = _BOARDS.get(name)
    if state is None or ("://" in url_or_name and key is not None and key != state.key):
        state = _BOARDS[name] = _BoardState(key)
    return state


def board(url_or_name: str = "board") -> Any:
    """The :class:`omniadrc._native.HostBoard` behind ``hostboard://NAME`` (made on first use)."""
    return _state(url_or_name).native


def reboot(url_or_name: str = "board") -> None:
    """Power-cycles the board: a fresh state (disarmed, no session), a new boot nonce, the
    same key sector."""
    state = _state(url_or_name)
    name = _parse(url_or_name)[0] if "://" in url_or_name else url_or_name
    _BOARDS[name] = _BoardState(state.key)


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
        self._state = _state(self.port)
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
