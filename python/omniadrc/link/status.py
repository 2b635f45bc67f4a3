"""``omniadrc status``: asks the board how it is, and prints the answer.

It sends ``status_request`` frames (a few, a quarter of a second apart, as the board may miss
the first bytes after the port opens) and prints the board's ``status`` report: armed and
running, the current session, the link counters since the board's reset, and the last safety
event (the board zeroing its command or disarming on its own). It never arms, configures or
moves anything, and it opens no session, so it can be run beside a live session.

Its frames are signed with ``--key FILE`` (the board's key; without it, the public key of a
board without one). With each request goes a ``hello`` with ``host_nonce`` 0, which every
board refuses without changing anything: its answer says whether the board takes our key,
so a wrong or missing key is one clear error line, not a silent timeout.

``--json`` prints one object::

    {"armed": bool, "running": bool, "keyed": bool, "insecure": bool,
     "configured": bool, "emulator": bool,
     "session": null | {"host_nonce": int}, "boot_nonce": int, "sessions": int,
     "board_time_us": int, "state_flags": [names], "counters": {...},
     "last_safety_event": null | {"kind": "zero_command" | "disarm",
                                  "ms_after_last_valid_pose": float | null}}
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

from omniadrc import _native
from omniadrc.link.errors import LinkError

#: ``since_valid_us`` of a safety event when the board had no valid pose to measure from.
NO_VALID_POSE = 0xFFFF_FFFF


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``omniadrc status``."""
    p.add_argument(
        "--port", required=True, metavar="URL",
        help="serial device or pyserial URL (/dev/ttyUSB0, /dev/rfcomm0, socket://127.0.0.1:N)",
    )
    p.add_argument("--baud", type=int, default=115200, help="baud rate (default 115200)")
    p.add_argument("--timeout", type=float, default=3.0, metavar="S",
                   help="how long to wait for the answer (default 3 s)")
    p.add_argument("--json", action="store_true", help="print the answer as one JSON object")
    p.add_argument("--key", default=None, metavar="FILE",
                   help="the board's link key file (omniadrc keygen; none for a board "
                   "without a key)")


def summary(report: dict[str, Any]) -> dict[str, Any]:
    """The ``--json`` object of a ``status`` report (see the module documentation)."""
    flags = report["state_flags"]
    f = _native.STATE_FLAGS
    event = report["last_safety_event"]
    if event is not None:
        since = event["since_valid_us"]
        event = {
            "kind": event["kind"],
            "ms_after_last_valid_pose": None if since == NO_VALID_POSE else since / 1000.0,
        }
    nonce = report["session_nonce"]
    return {
        "armed": bool(flags & f["armed"]),
        "running": bool(flags & f["running"]),
        "keyed": bool(flags & f["keyed"]),
        "insecure": bool(flags & f["insecure"]),
        "configured": bool(flags & f["configured"]),
        "emulator": bool(flags & f["emulator"]),
        "session": None if nonce == 0 else {"host_nonce": nonce},
        "boot_nonce": report["boot_nonce"],
        "sessions": report["sessions"],
        "board_time_us": report["board_time_us"],
        "state_flags": _native.state_flag_names(flags),
        "counters": dict(report["counters"]),
        "last_safety_event": event,
    }


def ask(
    url: str, baud: int = 115200, timeout: float = 3.0, key: bytes | None = None
) -> dict[str, Any]:
    """The board's ``status`` report on ``url``, asked with ``key`` (:class:`LinkError` when
    none comes, or when the board refuses the key)."""
    from omniadrc.link.serial_link import SerialLink
    from omniadrc.link.session import key_refusal

    link = SerialLink(url, baudrate=baud, key=key).open()
    try:
        seq = 1
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            # The key probe: a hello the board refuses whatever its state (nonce 0).
            link.send({"type": "hello", "host_nonce": 0, "virtual_time": False})
            link.send({"type": "status_request", "seq": seq})
            retry = min(deadline, time.monotonic() + 0.25)
            while time.monotonic() < retry:
                for r in link.poll(max(0.0, retry - time.monotonic())):
                    m = r.message
                    if m["type"] == "status" and 1 <= m["seq"] <= seq:
                        return m
                    if m["type"] == "session" and m["host_nonce"] == 0 and (
                        m["reason"] == "unauthenticated" or not link.auth.accept_reply(m)
                    ):
                        raise LinkError(key_refusal(url, m, link.auth.keyed))
            seq += 1
    finally:
        link.close()
    raise LinkError(
        f"the board does not answer on {url} (no status within {timeout:g} s): is the firmware "
        f"running, the baud rate right ({baud}), its protocol version "
        f"{_native.PROTOCOL_VERSION}?"
    )


def run(args: argparse.Namespace) -> int:
    """``omniadrc status``."""
    from omniadrc.link.keys import load

    key = load(args.key) if args.key else None
    st = summary(ask(args.port, args.baud, args.timeout, key))
    if args.json:
        print(json.dumps(st))
        return 0
    session = st["session"]
    print(f"board on {args.port}: " + ("armed" if st["armed"] else "disarmed")
          + (", running" if st["running"] else "")
          + (", configured" if st["configured"] else ", not configured")
          + (" (emulator)" if st["emulator"] else ""))
    print("  link key: " + ("yes" if st["keyed"] else "insecure on purpose (anyone can arm it)"
                            if st["insecure"] else "none (the board refuses to arm)"))
    print("  session: " + ("none since reset" if session is None
                           else f"host {session['host_nonce']:016x}")
          + f" ({st['sessions']} since reset), boot {st['boot_nonce']:016x}")
    print("  flags: " + ", ".join(st["state_flags"]))
    print("  counters: " + ", ".join(f"{k} {v}" for k, v in st["counters"].items()))
    ev = st["last_safety_event"]
    if ev is None:
        print("  last safety event: none since reset")
    else:
        ms = ev["ms_after_last_valid_pose"]
        when = ("with no valid pose before" if ms is None
                else f"{ms:.1f} ms after the last valid pose")
        print(f"  last safety event: {ev['kind'].replace('_', ' ')}, {when}")
    return 0
