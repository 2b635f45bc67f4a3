"""The host side of the link to the board: emulator launcher, serial link, sessions, pose
sources, fault injection and session logs.

The wire format is the core's (``omniadrc._native.encode_host`` … ``FrameDecoder``); nothing
here re-implements it.
"""

from omniadrc.link.errors import BoardRefused, EmulatorError, LinkError, MissingExtraError

__all__ = ["BoardRefused", "EmulatorError", "LinkError", "MissingExtraError"]
