"""Reads firmware/protocol/messages.toml, the one definition of the serial protocol, for the code generators."""

from __future__ import annotations

import struct
import tomllib
import zlib
from dataclasses import dataclass
from pathlib import Path

SCHEMA_PATH = Path(__file__).resolve().parent.parent / "firmware" / "protocol" / "messages.toml"
TYPES = {"u8": ("B", "uint8_t", 1), "u16": ("H", "uint16_t", 2), "u32": ("I", "uint32_t", 4),
         "i16": ("h", "int16_t", 2), "i32": ("i", "int32_t", 4)}


@dataclass(frozen=True)
class Field:
    name: str
    type: str
    count: int = 1  # fixed array length; 1 for a scalar
    max: int = 0  # bytes fields only

    @property
    def is_bytes(self) -> bool:
        return self.type == "bytes"


@dataclass(frozen=True)
class Message:
    name: str
    id: int
    sender: str
    reliable: bool
    fields: tuple[Field, ...]
    doc: str = ""

    @property
    def fixed_format(self) -> str:
        """struct format of the fixed part (every field but a trailing bytes field)."""
        return "<" + "".join((str(f.count) if f.count > 1 else "") + TYPES[f.type][0]
                             for f in self.fields if not f.is_bytes)

    @property
    def max_payload(self) -> int:
        size = struct.calcsize(self.fixed_format)
        return size + sum(1 + f.max for f in self.fields if f.is_bytes)

    @property
    def class_name(self) -> str:
        return "".join(part.capitalize() for part in self.name.split("_"))


@dataclass(frozen=True)
class Schema:
    version: int
    hash: int
    enums: dict[str, dict[str, int]]
    messages: tuple[Message, ...]
    link_baud: int  # the serial line rate of the board images and the host's default


def load(path: Path = SCHEMA_PATH) -> Schema:
    raw = path.read_bytes()
    doc = tomllib.loads(raw.decode())
    messages = []
    ids = set()
    for m in doc["message"]:
        fields = tuple(Field(f["name"], f["type"], int(f.get("count", 1)), int(f.get("max", 0))) for f in m["fields"])
        for k, f in enumerate(fields):
            if f.type not in TYPES and f.type != "bytes":
                raise ValueError(f"{path}: message {m['name']}: unknown field type {f.type}")
            if f.is_bytes and (k != len(fields) - 1 or not 0 < f.max <= 255):
                raise ValueError(f"{path}: message {m['name']}: a bytes field must be last, with 1 <= max <= 255")
        if m["id"] in ids or not 0 < m["id"] < 256:
            raise ValueError(f"{path}: message {m['name']}: id {m['id']} repeated or out of range")
        ids.add(m["id"])
        messages.append(Message(m["name"], int(m["id"]), m["from"], bool(m.get("reliable", False)), fields))
    # the hash covers the file's bytes: any change to the definition, comments included, is a new schema
    baud = doc.get("link_baud")
    if not isinstance(baud, int) or baud <= 0:
        raise ValueError(f"{path}: link_baud must be a positive integer (the serial line rate)")
    return Schema(int(doc["protocol_version"]), zlib.crc32(raw), {k: dict(v) for k, v in doc["enums"].items()},
                  tuple(messages), baud)
