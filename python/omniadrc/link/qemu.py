"""The project's one QEMU command line for the emulated board (STM32F405 ``netduinoplus2``).

Every caller builds its command here: the host link's :class:`~omniadrc.link.emulator.Emulator`
(``omniadrc emulate``, ``stream --port emulator``, ``demo``, the tests) and
``scripts/firmware.sh`` (``test``, ``bench``, ``emulate``), which runs this file as a script
before any virtual environment exists (so it imports nothing from the package)::

    python3 python/omniadrc/link/qemu.py --image firmware/out/emulator/core_tests.elf
    python3 python/omniadrc/link/qemu.py --image IMAGE --port 4550 --icount instructions

prints the arguments one per line (``mapfile -t`` in bash).

- ``-M netduinoplus2 -nographic -monitor none``: the board, no display, no monitor on stdio.
- ``-semihosting-config enable=on,target=native``: the firmware's console (stderr) and its exit
  status (``SYS_EXIT_EXTENDED``), how the on-chip tests report.
- ``-serial``: USART1, the firmware's link UART, on a loopback TCP server (``nodelay=on``:
  without it Nagle's algorithm holds each small frame for a delayed ACK) or ``null``.
- ``-icount``: see :data:`ICOUNT`.
- ``-device loader,file=KEY,addr=0x080E0000``: the link key file into the key sector (flash
  sector 11, :data:`KEY_SECTOR_ADDRESS`), where the firmware reads it at boot, as on the
  Discovery after ``st-flash write KEY 0x080E0000``. Without it the sector reads as zero: no
  key (the board refuses to arm).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

#: ``-icount`` settings by name. ``instructions``: one virtual nanosecond per instruction, so
#: the firmware's SysTick counts instructions (``step_cost``), and the guest's idle time passes
#: in real time (a live session's clock must not jump ahead while the board waits).
#: ``count-only``: the same count, idle time skipped (the step benchmark never idles, and runs
#: faster so).
ICOUNT = {
    "instructions": "shift=0,align=off,sleep=on",
    "count-only": "shift=0,align=off,sleep=off",
}


#: Flash address of the link key (the first bytes of sector 11; firmware/memory.x).
KEY_SECTOR_ADDRESS = 0x080E0000


def qemu_command(
    image: str,
    port: int | None = None,
    icount: str | None = None,
    qemu: str = "qemu-system-arm",
    key_file: str | None = None,
) -> list[str]:
    """The command that runs ``image``, its link UART on ``127.0.0.1:port`` (``None``: no
    serial port). ``icount`` is a ``-icount`` argument (a value of :data:`ICOUNT`) or ``None``
    (virtual time follows the wall clock). ``key_file``: the link key loaded into the key
    sector (``None``: no key)."""
    serial = "null" if port is None else f"tcp:127.0.0.1:{port},server=on,wait=off,nodelay=on"
    cmd = [
        qemu,
        "-M", "netduinoplus2",
        "-nographic",
        "-monitor", "none",
        "-semihosting-config", "enable=on,target=native",
    ]
    if icount:
        cmd += ["-icount", icount]
    if key_file:
        cmd += ["-device", f"loader,file={key_file},addr={KEY_SECTOR_ADDRESS:#010x}"]
    return cmd + ["-serial", serial, "-kernel", str(image)]


def main(argv: Sequence[str] | None = None) -> int:
    """Prints :func:`qemu_command` one argument per line."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--image", required=True)
    p.add_argument("--port", type=int, default=None, help="link UART's TCP port (default: none)")
    p.add_argument("--icount", choices=sorted(ICOUNT), default=None)
    p.add_argument("--qemu", default="qemu-system-arm")
    p.add_argument("--key", default=None, help="link key file for the key sector")
    a = p.parse_args(argv)
    if a.port is not None and not 1 <= a.port <= 65535:
        p.error(f"--port must be a TCP port number, got {a.port}")
    icount = ICOUNT[a.icount] if a.icount else None
    sys.stdout.write("\n".join(qemu_command(a.image, a.port, icount, a.qemu, a.key)) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
