#!/usr/bin/env python3
"""Flash and RAM use of a firmware ELF, and ELF -> flat BIN without binutils.

    elf_image.py size IMAGE.elf [--flash-goal KIB] [--ram-goal KIB]
    elf_image.py bin IMAGE.elf OUT.bin

Flash = every allocated section stored in the image (.vector_table, .text, .rodata and the
initial values of .data). Static RAM = .data + .bss + .uninit (allocated sections in the RAM
region). The stack is not static: it grows down from the top of RAM (memory.x requires at
least 16 KiB between the end of static RAM and the top). A 32-bit little-endian ARM ELF is
read directly (standard library only).
"""

from __future__ import annotations

import argparse
import struct
import sys
from dataclasses import dataclass

FLASH = (0x0800_0000, 1024 * 1024)
RAM = (0x2000_0000, 128 * 1024)
SHF_ALLOC = 0x2
SHT_NOBITS = 8
PT_LOAD = 1


@dataclass
class Section:
    name: str
    kind: int
    flags: int
    addr: int
    offset: int
    size: int


@dataclass
class Segment:
    kind: int
    offset: int
    vaddr: int
    paddr: int
    filesz: int


def read_elf(path: str) -> tuple[bytes, list[Section], list[Segment]]:
    data = open(path, "rb").read()
    if data[:4] != b"\x7fELF" or data[4] != 1 or data[5] != 1:
        raise SystemExit(f"{path}: not a 32-bit little-endian ELF")
    (_, _, _, _, phoff, shoff, _, _, phentsize, phnum, shentsize, shnum, shstrndx) = (
        struct.unpack_from("<HHIIIIIHHHHHH", data, 16)
    )
    raw = [struct.unpack_from("<IIIIIIIIII", data, shoff + i * shentsize) for i in range(shnum)]
    strtab = raw[shstrndx]
    names = data[strtab[4] : strtab[4] + strtab[5]]

    def name(offset: int) -> str:
        return names[offset : names.index(b"\0", offset)].decode()

    sections = [Section(name(r[0]), r[1], r[2], r[3], r[4], r[5]) for r in raw]
    segments = []
    for i in range(phnum):
        p = struct.unpack_from("<IIIIIIII", data, phoff + i * phentsize)
        segments.append(Segment(p[0], p[1], p[2], p[3], p[4]))
    return data, sections, segments


def inside(addr: int, region: tuple[int, int]) -> bool:
    return region[0] <= addr < region[0] + region[1]


def size(path: str, flash_goal: float | None, ram_goal: float | None) -> int:
    _, sections, _ = read_elf(path)
    alloc = [s for s in sections if s.flags & SHF_ALLOC and s.size > 0]
    flash = {s.name: s.size for s in alloc if inside(s.addr, FLASH)}
    ram_sections = [s for s in alloc if inside(s.addr, RAM)]
    ram = {s.name: s.size for s in ram_sections}
    # .data lives in RAM and its initial values in flash.
    flash_total = sum(flash.values()) + sum(s.size for s in ram_sections if s.kind != SHT_NOBITS)
    ram_total = sum(ram.values())
    ram_end = max((s.addr + s.size for s in ram_sections), default=RAM[0])
    stack_room = RAM[0] + RAM[1] - ram_end
    detail_flash = ", ".join(f"{k} {v}" for k, v in flash.items())
    detail_ram = ", ".join(f"{k} {v}" for k, v in ram.items()) or "none"
    print(f"{path}:")
    print(
        f"  flash: {flash_total} bytes ({flash_total / 1024:.1f} KiB) [{detail_flash}"
        f"{', .data init ' + str(ram.get('.data', 0)) if '.data' in ram else ''}]"
    )
    print(f"  static RAM: {ram_total} bytes ({ram_total / 1024:.1f} KiB) [{detail_ram}]")
    print(
        f"  stack: grows down from 0x{RAM[0] + RAM[1]:08x}, {stack_room} bytes"
        f" ({stack_room / 1024:.1f} KiB) above static RAM"
    )
    status = 0
    if flash_goal is not None:
        ok = flash_total <= flash_goal * 1024
        print(f"  goal flash <= {flash_goal:g} KiB: {'met' if ok else 'MISSED'}")
        status |= not ok
    if ram_goal is not None:
        ok = ram_total <= ram_goal * 1024
        print(f"  goal static RAM <= {ram_goal:g} KiB: {'met' if ok else 'MISSED'}")
        status |= not ok
    return status


def to_bin(path: str, out: str) -> int:
    """Flat image of the loadable bytes at their load (physical) addresses, from the lowest."""
    data, _, segments = read_elf(path)
    loads = [s for s in segments if s.kind == PT_LOAD and s.filesz > 0]
    if not loads:
        raise SystemExit(f"{path}: no loadable segment")
    base = min(s.paddr for s in loads)
    end = max(s.paddr + s.filesz for s in loads)
    if not inside(base, FLASH) or end > FLASH[0] + FLASH[1]:
        raise SystemExit(f"{path}: loadable bytes outside flash (0x{base:08x}..0x{end:08x})")
    image = bytearray(b"\xff" * (end - base))
    for s in loads:
        image[s.paddr - base : s.paddr - base + s.filesz] = data[s.offset : s.offset + s.filesz]
    open(out, "wb").write(image)
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p_size = sub.add_parser("size", help="print flash and static RAM use")
    p_size.add_argument("elf")
    p_size.add_argument("--flash-goal", type=float, help="KiB; exit 1 when exceeded")
    p_size.add_argument("--ram-goal", type=float, help="KiB; exit 1 when exceeded")
    p_bin = sub.add_parser("bin", help="write a flat binary of the flash image")
    p_bin.add_argument("elf")
    p_bin.add_argument("out")
    args = parser.parse_args()
    if args.command == "size":
        return size(args.elf, args.flash_goal, args.ram_goal)
    return to_bin(args.elf, args.out)


if __name__ == "__main__":
    sys.exit(main())
