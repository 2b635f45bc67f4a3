"""Link key files: ``omniadrc keygen`` writes them, ``--key FILE`` reads them.

A key file is the 32 bytes of the pre-shared link key, raw: the same file is flashed into the
Discovery's key sector (``st-flash write KEY 0x080E0000``), loaded into the emulator's
(``omniadrc emulate --key KEY``) and given to the host (``stream``/``status --key KEY``); see
``docs/security.md``. The cryptography is the core's (``omniadrc._native.LinkAuth``); this
module only reads and writes files.

- :func:`generate` draws a key from the operating system's generator (``secrets``) and
  writes it with mode 0600, refusing to overwrite any existing file.
- :func:`load` reads one and checks it: 32 bytes, not an erased sector (all 0xFF) nor all
  zero, which a board reads as "no key". The insecure marker (``keygen --insecure``) is
  refused where a key is needed and accepted by :func:`load_board_key` (the emulator).
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path

from omniadrc import _native

#: Bytes of a link key.
KEY_LEN = int(_native.LINK_KEY_LEN)

#: How the key file gets onto a Discovery (printed by ``omniadrc keygen``).
KEY_SECTOR_HINT = (
    "flash it into the board's key sector with `st-flash write {path} 0x080E0000` (or "
    "`probe-rs download --chip STM32F407VGTx --binary-format bin --base-address 0x080E0000 "
    "{path}`), and give the host --key {path}"
)

#: The key-sector content of a board started insecure on purpose.
INSECURE_MARKER = bytes(_native.INSECURE_KEY_MARKER)


class KeyFileError(ValueError):
    """A key file is missing, unreadable or not a link key (one-line message)."""


def generate(path: str | Path, insecure: bool = False) -> Path:
    """Writes a new random key (or, ``insecure``, the insecure marker) to ``path``, mode
    0600; :class:`KeyFileError` if the file exists (never overwritten) or cannot be made."""
    p = Path(path)
    data = INSECURE_MARKER if insecure else _new_key()
    try:
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise KeyFileError(f"{p}: already exists; a key file is never overwritten") from None
    except OSError as exc:
        raise KeyFileError(f"{p}: cannot create the key file: {exc.strerror}") from None
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, data)
    finally:
        os.close(fd)
    return p


def _new_key() -> bytes:
    while True:
        key = secrets.token_bytes(KEY_LEN)
        if _native.link_key_kind(key) == "key":
            return key


def _read(path: str | Path) -> bytes:
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise KeyFileError(f"{p}: no such key file (make one with `omniadrc keygen --out {p}`)")\
            from None
    except OSError as exc:
        raise KeyFileError(f"{p}: cannot read the key file: {exc.strerror}") from None
    if len(data) != KEY_LEN:
        raise KeyFileError(
            f"{p}: not a link key ({len(data)} bytes, a key file holds exactly {KEY_LEN})"
        )
    return data


def load(path: str | Path) -> bytes:
    """The key in ``path`` (for the host); :class:`KeyFileError` when it is not one."""
    data = _read(path)
    kind = _native.link_key_kind(data)
    if kind == "missing":
        raise KeyFileError(f"{path}: not a link key (all 0xFF or all zero reads as no key)")
    if kind == "insecure":
        raise KeyFileError(
            f"{path}: the insecure marker, not a key (a host needs no key for an insecure board)"
        )
    return data


def load_board_key(path: str | Path) -> bytes:
    """The key-sector content in ``path`` for a board: a key or the insecure marker."""
    data = _read(path)
    if _native.link_key_kind(data) == "missing":
        raise KeyFileError(f"{path}: not a link key (all 0xFF or all zero reads as no key)")
    return data
