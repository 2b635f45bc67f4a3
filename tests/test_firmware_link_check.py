"""The firmware's emulator image end to end over its link UART, under pytest: the checks of
``firmware/tools/emulator_check.py`` (refusal reasons, one telemetry per pose, the imposed
delay, the closed loop through an independent kinematic plant, pose gating, CRC errors and
resynchronisation, the sample grid, occlusion, link silence on the host's clock, sessions,
an absurd ``seq``, a silent live host disarmed at 150 ms), with QEMU counting instructions
(``-icount``) so that ``step_cost`` is exact. The same file is a script for a quick look
(``scripts/firmware.sh link-check``)."""

from __future__ import annotations

import importlib.util
import shutil
from pathlib import Path

import pytest

from omniadrc.link.emulator import EmulatorError, default_image

ROOT = Path(__file__).resolve().parents[1]


def _image() -> Path | None:
    if shutil.which("qemu-system-arm") is None:
        return None
    try:
        return Path(default_image())
    except EmulatorError:
        return None


IMAGE = _image()


@pytest.mark.skipif(IMAGE is None, reason="qemu-system-arm or the emulator image is missing")
def test_the_emulated_board_passes_every_link_check():
    spec = importlib.util.spec_from_file_location(
        "emulator_check", ROOT / "firmware/tools/emulator_check.py"
    )
    assert spec is not None and spec.loader is not None
    check = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(check)
    c = check.check_image(IMAGE, steps=2000, icount=True)
    assert c.failures == [], c.failures
    assert c.passed >= 51, "a check did not run"
