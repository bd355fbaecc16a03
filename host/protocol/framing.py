"""Frames of the serial protocol: type, sequence number, payload and CRC-16, COBS-encoded and 0x00-terminated.

COBS comes from the `cobs` package; the CRC is CRC-16/CCITT-FALSE (binascii.crc_hqx with 0xFFFF). The C++ side is
firmware/lib/core/framing.cpp.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass

from cobs import cobs

from host.protocol.messages import MAX_PAYLOAD

HEADER = struct.Struct("<BB")
MAX_FRAME = HEADER.size + MAX_PAYLOAD + 2  # decoded bytes


class FrameError(ValueError):
    """Bytes between two delimiters that are not a valid frame."""


@dataclass
class Frame:
    type: int
    seq: int
    payload: bytes


def crc16(data: bytes) -> int:
    return binascii.crc_hqx(data, 0xFFFF)


def encode(type_: int, seq: int, payload: bytes) -> bytes:
    body = HEADER.pack(type_, seq & 0xFF) + payload
    if len(body) + 2 > MAX_FRAME:
        raise FrameError(f"payload of {len(payload)} bytes exceeds the protocol's {MAX_PAYLOAD}")
    return cobs.encode(body + struct.pack("<H", crc16(body))) + b"\x00"


def decode(encoded: bytes) -> Frame:
    """One frame from the bytes between delimiters (without the 0x00)."""
    try:
        raw = cobs.decode(encoded)
    except cobs.DecodeError as exc:
        raise FrameError(f"bad COBS: {exc}") from None
    if len(raw) < HEADER.size + 2 or len(raw) > MAX_FRAME:
        raise FrameError(f"frame of {len(raw)} bytes")
    body, (crc,) = raw[:-2], struct.unpack("<H", raw[-2:])
    if crc16(body) != crc:
        raise FrameError("CRC mismatch")
    type_, seq = HEADER.unpack_from(body)
    return Frame(type_, seq, bytes(body[HEADER.size:]))


class Deframer:
    """Splits a byte stream into frames; counts what it had to drop."""

    def __init__(self):
        self.buffer = bytearray()
        self.bad_frames = 0

    def feed(self, data: bytes) -> list[Frame]:
        self.buffer += data
        frames = []
        while True:
            end = self.buffer.find(0)
            if end < 0:
                if len(self.buffer) > 2 * MAX_FRAME:  # no delimiter for too long: line noise, drop it
                    self.buffer.clear()
                    self.bad_frames += 1
                return frames
            chunk = bytes(self.buffer[:end])
            del self.buffer[:end + 1]
            if not chunk:
                continue
            try:
                frames.append(decode(chunk))
            except FrameError:
                self.bad_frames += 1
