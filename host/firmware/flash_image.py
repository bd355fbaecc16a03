"""Upload images for the STM32F4 boards that keep the stored parameters: the ELF's regions, a DfuSe file of them, a flash model.

The linker script (firmware/src/stm32/stm32f4.ld) leaves flash sectors 1-2 to the two parameter slots and 6-7
to the weight slots, so an image has two regions: the vector table in sector 0 and the code from sector 3 on.
A raw firmware.bin from 0x08000000 spans sectors 1-2 as filler, and every loader that writes it (dfu-util
-s 0x08000000, st-flash write, J-Link loadbin, stm32flash) erases them first: the saved parameters are lost.
What keeps them:

- USB DFU (the ROM loader): a DfuSe file with one element per region. dfu-util erases only the sectors an
  element covers (dfuse_dnload_element in dfu-util 0.11's dfuse.c), and so does `flash_like_a_loader` below.
- ST-LINK (PlatformIO's `stlink` runs OpenOCD's `program` on the ELF when the board names no upload offset):
  OpenOCD ends a write run where the next region is a whole sector or more away (FLASH_WRITE_GAP_SECTOR in
  src/flash/nor/core.c), so it erases sector 0 and sectors 3-5, never 1-2. `openocd_runs` follows that rule.
- st-flash: one `write` per region file (`region_files`), each erasing only the sectors it covers.

Standard library only: tools/pio_upload.py loads this file inside PlatformIO's own Python.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

FLASH_BASE = 0x08000000
PARAM_SECTORS = (1, 2)  # stm32f4.ld and InternalFlash (board.cpp): the two parameter slots
WEIGHT_SECTORS = (6, 7)  # the two weight slots
ST_DFU_VID, ST_DFU_PID = 0x0483, 0xDF11  # the STM32 ROM loader's USB ids (PlatformIO's default build.hwids)
# the ROM loader moves at most this many bytes per DFU_DNLOAD (wTransferSize; 2048 on the F4s): an element that
# fits one transfer leaves the loader's address pointer at its start
ONE_TRANSFER = 1024
PT_LOAD = 1


class FlashImageError(ValueError):
    """An image that would overwrite the kept sectors, or a file that is not what it claims to be."""


@dataclass(frozen=True)
class Region:
    address: int
    data: bytes

    @property
    def end(self) -> int:
        return self.address + len(self.data)


def sectors(flash_bytes: int = 1 << 20) -> list[tuple[int, int]]:
    """(address, size) of each sector of an STM32F405/F446: 4 x 16 KB, 64 KB, then 128 KB (RM0090, RM0390)."""
    out, address = [], FLASH_BASE
    for size in [16 << 10] * 4 + [64 << 10] + [128 << 10] * 7:
        if address >= FLASH_BASE + flash_bytes:
            break
        out.append((address, size))
        address += size
    return out


def sectors_of(address: int, size: int, layout=None) -> list[int]:
    """The sector numbers [address, address + size) touches; a byte outside the flash is an error."""
    layout = layout or sectors()
    if size <= 0:
        return []
    if address < layout[0][0] or address + size > layout[-1][0] + layout[-1][1]:
        raise FlashImageError(f"0x{address:08x}..0x{address + size - 1:08x} is outside the flash")
    return [k for k, (start, length) in enumerate(layout) if start < address + size and address < start + length]


def elf_regions(path: Path) -> list[Region]:
    """The bytes an ELF puts into flash: its PT_LOAD segments with file contents, at their load (physical)
    addresses, the way OpenOCD and GDB load them; touching segments are merged (.text, then .data's image)."""
    raw = Path(path).read_bytes()
    if raw[:4] != b"\x7fELF" or raw[4] != 1 or raw[5] != 1:
        raise FlashImageError(f"{path} is not a 32-bit little-endian ELF file")
    phoff, = struct.unpack_from("<I", raw, 28)
    phentsize, phnum = struct.unpack_from("<HH", raw, 42)
    found = []
    for k in range(phnum):
        p_type, p_offset, _vaddr, p_paddr, p_filesz = struct.unpack_from("<5I", raw, phoff + k * phentsize)
        if p_type == PT_LOAD and p_filesz:
            found.append(Region(p_paddr, raw[p_offset:p_offset + p_filesz]))
    merged: list[Region] = []
    for r in sorted(found, key=lambda r: r.address):
        if merged and r.address < merged[-1].end:
            raise FlashImageError(f"{path}: load segments overlap at 0x{r.address:08x}")
        if merged and r.address == merged[-1].end:
            merged[-1] = Region(merged[-1].address, merged[-1].data + r.data)
        else:
            merged.append(r)
    return merged


def check_keeps(regions: list[Region], keep=PARAM_SECTORS + WEIGHT_SECTORS, layout=None) -> None:
    """Raise unless the regions leave every sector in `keep` alone."""
    for r in regions:
        hit = sorted(set(sectors_of(r.address, len(r.data), layout)) & set(keep))
        if hit:
            raise FlashImageError(f"the image writes 0x{r.address:08x}..0x{r.end - 1:08x}, over flash sector(s) "
                                  f"{', '.join(map(str, hit))} that hold the stored parameters or weights")


def _dfu_suffix(body: bytes, vid: int, pid: int, bcd_dfu: int) -> bytes:
    # DFU 1.1 suffix: bcdDevice, idProduct, idVendor, bcdDFU, "UFD", bLength, then dwCRC: CRC-32 of every byte
    # before it, without the final inversion (zlib's crc32 inverts, so undo it)
    head = struct.pack("<HHHH3sB", 0xFFFF, pid, vid, bcd_dfu, b"UFD", 16)
    crc = zlib.crc32(body + head) ^ 0xFFFFFFFF
    return head + struct.pack("<I", crc)


def dfuse(regions: list[Region], vid: int = ST_DFU_VID, pid: int = ST_DFU_PID, alt: int = 0,
          name: str = "Internal Flash") -> bytes:
    """A DfuSe file (ST UM0391: prefix, one target, one element per region, DFU suffix with bcdDFU 1.1a).

    The element at the flash origin comes last and must fit one transfer: dfu-util's `-s :leave` (an address
    is refused for DfuSe files) leaves with the loader's address pointer where the last chunk went, and the
    loader starts the application from the vector table there."""
    regions = sorted(regions, key=lambda r: (r.address == FLASH_BASE, r.address))
    if not any(r.address == FLASH_BASE for r in regions):
        raise FlashImageError(f"no region at the flash origin 0x{FLASH_BASE:08x}: the image has no vector table")
    if len(regions[-1].data) > ONE_TRANSFER:
        raise FlashImageError(f"the vector table region is {len(regions[-1].data)} bytes, more than one DFU "
                              f"transfer ({ONE_TRANSFER}): after the upload the loader would not start it")
    elements = b"".join(struct.pack("<II", r.address, len(r.data)) + r.data for r in regions)
    label = name.encode()[:254]
    target = struct.pack("<6sBI255sII", b"Target", alt, 1, label, len(elements), len(regions)) + elements
    prefix_size = 11
    prefix = struct.pack("<5sBIB", b"DfuSe", 1, prefix_size + len(target), 1)
    body = prefix + target
    return body + _dfu_suffix(body, vid, pid, 0x011A)


def read_dfuse(data: bytes) -> tuple[int, int, list[Region]]:
    """(vendor id, product id, elements in file order) of a DfuSe file, checking what dfu-util checks:
    the suffix and its CRC, the DfuSe and Target signatures, and the sizes."""
    if len(data) < 16 + 11 + 274:
        raise FlashImageError("too short for a DfuSe file")
    body, suffix = data[:-16], data[-16:]
    _device, pid, vid, bcd, ufd, length, crc = struct.unpack("<HHHH3sBI", suffix)
    if ufd != b"UFD" or length != 16:
        raise FlashImageError("no DFU suffix")
    if crc != zlib.crc32(data[:-4]) ^ 0xFFFFFFFF:
        raise FlashImageError("the DFU suffix CRC does not match the file")
    if bcd != 0x011A:
        raise FlashImageError(f"bcdDFU 0x{bcd:04x} is not DfuSe's 0x011a")
    sig, version, image_size, targets = struct.unpack_from("<5sBIB", body, 0)
    if sig != b"DfuSe" or version != 1 or image_size != len(body):
        raise FlashImageError("not a DfuSe 1 image, or its size field is wrong")
    at, out = 11, []
    for _ in range(targets):
        tsig, _alt, _named, _label, tsize, count = struct.unpack_from("<6sBI255sII", body, at)
        if tsig != b"Target":
            raise FlashImageError("no Target signature")
        at += 274
        end = at + tsize
        for _ in range(count):
            address, size = struct.unpack_from("<II", body, at)
            at += 8
            if at + size > end:
                raise FlashImageError("an element runs past its target")
            out.append(Region(address, body[at:at + size]))
            at += size
        if at != end:
            raise FlashImageError("a target's size does not match its elements")
    if at != len(body):
        raise FlashImageError("bytes left over after the last target")
    return vid, pid, out


def openocd_runs(regions: list[Region], layout=None) -> list[Region]:
    """The write runs of OpenOCD's `flash write_image erase` (core.c, flash_write_unlock_verify): regions in one
    bank are joined, the gap padded with 0xFF, unless the gap covers the whole sector after the one the run ends
    in (FLASH_WRITE_GAP_SECTOR, the default of a flash bank); each run is then padded to its last sector's end."""
    layout = layout or sectors()
    runs: list[Region] = []
    for r in sorted(regions, key=lambda r: r.address):
        if runs:
            last = runs[-1]
            following = sectors_of(last.end - 1, 1, layout)[0] + 1
            whole_gap = following < len(layout) and sum(layout[following]) <= r.address
            if not whole_gap:
                runs[-1] = Region(last.address, last.data + b"\xff" * (r.address - last.end) + r.data)
                continue
        runs.append(r)
    return runs


class Flash:
    """An STM32F4's flash as a loader sees it: erase a sector to 0xFF, programming only clears bits."""

    def __init__(self, flash_bytes: int = 1 << 20):
        self.layout = sectors(flash_bytes)
        self.mem = bytearray(b"\xff" * flash_bytes)

    def sector(self, k: int) -> bytes:
        start, size = self.layout[k]
        return bytes(self.mem[start - FLASH_BASE:start - FLASH_BASE + size])

    def put_sector(self, k: int, data: bytes) -> None:
        """Store bytes the firmware wrote (a parameter record, say): the sector erased, then programmed."""
        start, size = self.layout[k]
        if len(data) > size:
            raise FlashImageError(f"{len(data)} bytes do not fit sector {k} ({size} bytes)")
        self.erase(k)
        self._program(start, data)

    def erase(self, k: int) -> None:
        start, size = self.layout[k]
        self.mem[start - FLASH_BASE:start - FLASH_BASE + size] = b"\xff" * size

    def _program(self, address: int, data: bytes) -> None:
        at = address - FLASH_BASE
        self.mem[at:at + len(data)] = bytes(a & b for a, b in zip(self.mem[at:at + len(data)], data))

    def write_like_a_loader(self, region: Region) -> list[int]:
        """What dfu-util does with one element (and st-flash with one file): erase every sector the region
        touches, then program it. Returns the sectors erased."""
        erased = sectors_of(region.address, len(region.data), self.layout)
        for k in erased:
            self.erase(k)
        self._program(region.address, region.data)
        return erased

    def read(self, address: int, size: int) -> bytes:
        return bytes(self.mem[address - FLASH_BASE:address - FLASH_BASE + size])


def region_files(regions: list[Region], out_dir: Path, stem: str = "firmware") -> list[tuple[Path, int]]:
    """One raw file per region, named by its address, for loaders that take a .bin and an address (st-flash)."""
    out = []
    for r in regions:
        path = Path(out_dir) / f"{stem}-0x{r.address:08x}.bin"
        path.write_bytes(r.data)
        out.append((path, r.address))
    return out
