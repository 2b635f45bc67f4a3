"""Where the firmware images are found: the wheel's package data first (``make wheel``), then a
checkout's ``firmware/out/``; ``omniadrc firmware-path`` prints the one to flash."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from omniadrc.link import emulator
from omniadrc.link.emulator import EmulatorError, firmware_image

ROOT = Path(__file__).parents[1]
BUILT = ROOT / "firmware/out/discovery/omniadrc.elf"
needs_build = pytest.mark.skipif(not BUILT.is_file(), reason="run `make firmware` first")


@needs_build
def test_packaged_images_come_first(tmp_path, monkeypatch):
    packaged = tmp_path / "images"
    (packaged / "discovery").mkdir(parents=True)
    shutil.copy(BUILT, packaged / "discovery/omniadrc.elf")
    monkeypatch.setattr(emulator, "PACKAGED_IMAGE_DIR", packaged)
    assert firmware_image() == packaged / "discovery/omniadrc.elf"
    # Not packaged: the checkout's build output.
    assert firmware_image("discovery", "bin") == ROOT / "firmware/out/discovery/omniadrc.bin"
    monkeypatch.setattr(emulator, "PACKAGED_IMAGE_DIR", tmp_path / "none")
    assert firmware_image() == BUILT
    assert emulator.default_image() == ROOT / "firmware/out/emulator/omniadrc.elf"


def test_missing_image_says_how_to_build(tmp_path, monkeypatch):
    monkeypatch.setattr(emulator, "PACKAGED_IMAGE_DIR", tmp_path / "none")
    monkeypatch.setattr(emulator, "repository_root", lambda: None)
    with pytest.raises(EmulatorError, match="make firmware"):
        firmware_image("discovery", "bin")
    with pytest.raises(ValueError, match="board must be one of emulator, discovery"):
        firmware_image("nucleo")
    with pytest.raises(ValueError, match="format must be elf or bin"):
        firmware_image("discovery", "hex")


@needs_build
def test_cli_prints_the_image_to_flash(cli):
    r = cli(["firmware-path"])
    assert r.returncode == 0, r.stderr
    assert Path(r.stdout.strip()).samefile(BUILT)
    r = cli(["firmware-path", "--link-echo", "--bin"])
    assert r.returncode == 0, r.stderr
    assert Path(r.stdout.strip()).name == "link_echo.bin"
    r = cli(["firmware-path", "--board", "emulator", "--bin"])
    assert r.returncode == 2
    assert "only the discovery build has a BIN" in r.stderr and len(r.stderr.splitlines()) == 1
