"""Exceptions of the host link.

All of them derive from ``OSError`` or ``ValueError`` so that the ``omniadrc`` command line turns
them into one-line messages (exit status 1 for ``OSError``, 2 for ``ValueError``), never a
traceback.
"""

from __future__ import annotations


class LinkError(OSError):
    """The serial link failed (port missing, lost for good, board not answering)."""


class EmulatorError(OSError):
    """QEMU or the emulator image is missing, or QEMU did not come up."""


class MissingExtraError(OSError):
    """An optional driver package is not installed.

    The message names the package extra to install, e.g. ``pip install 'omniadrc[vicon]'``.
    """

    def __init__(self, module: str, extra: str) -> None:
        super().__init__(
            f"the Python module {module!r} is not installed: "
            f"pip install 'omniadrc[{extra}]'"
        )
        self.module = module
        self.extra = extra


class BoardRefused(LinkError):
    """The board acknowledged a command with a refusal (``reason`` is the ack reason text)."""

    def __init__(self, command: str, reason: str) -> None:
        super().__init__(f"the board refused {command}: {reason}")
        self.command = command
        self.reason = reason
