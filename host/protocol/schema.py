"""Reads firmware/protocol/messages.toml, the one definition of the serial protocol, for the code generators."""

from __future__ import annotations

import struct
import tomllib
import zlib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path


def _schema_path() -> Path:
    """The checkout's firmware/protocol/messages.toml; in an installed wheel, that file as package data (setup.py)."""
    checkout = Path(__file__).resolve().parents[2] / "firmware" / "protocol" / "messages.toml"
    if checkout.is_file():  # the source itself first, so a stale installed copy can never shadow an edit
        return checkout
    return Path(str(resources.files("host") / "protocol_data" / "messages.toml"))


SCHEMA_PATH = _schema_path()
TYPES = {"u8": ("B", "uint8_t", 1), "u16": ("H", "uint16_t", 2), "u32": ("I", "uint32_t", 4),
         "i16": ("h", "int16_t", 2), "i32": ("i", "int32_t", 4)}
# A count may name a size of the firmware build instead of a number: one value per cable, or per face of the region
# guard. The build fixes both at compile time (C++: the constants here); the host learns them from the handshake.
SYMBOLIC_COUNTS = {"cables": "kInputs", "faces": "kRegionFaces"}
DEFAULT_CABLES = 3  # the count of the default build, which every symbolic field takes when none is given


@dataclass(frozen=True)
class Field:
    name: str
    type: str
    count: int | str = 1  # fixed array length (1 for a scalar), or a SYMBOLIC_COUNTS name
    max: int = 0  # bytes fields only
    unit: str = ""  # documentation only: docs/protocol.md and the generated comments
    doc: str = ""
    enum: str = ""  # the enum its values come from, if any (documentation only)

    @property
    def is_bytes(self) -> bool:
        return self.type == "bytes"

    @property
    def symbolic(self) -> bool:
        return isinstance(self.count, str)

    def length(self, cables: int = DEFAULT_CABLES) -> int:
        """The array's length in a build of `cables` cables."""
        if self.count == "cables":
            return cables
        if self.count == "faces":
            from host.data.region import face_count  # the region guard's faces: one rule for every layer

            return face_count(cables)
        return self.count

    @property
    def is_array(self) -> bool:
        return self.symbolic or self.count > 1


@dataclass(frozen=True)
class Message:
    name: str
    id: int
    sender: str
    reliable: bool
    fields: tuple[Field, ...]
    doc: str = ""

    def fixed_format(self, cables: int = DEFAULT_CABLES) -> str:
        """struct format of the fixed part (every field but a trailing bytes field) in a build of `cables`."""
        return "<" + "".join((str(f.length(cables)) if f.is_array else "") + TYPES[f.type][0]
                             for f in self.fields if not f.is_bytes)

    def max_payload(self, cables: int = DEFAULT_CABLES) -> int:
        size = struct.calcsize(self.fixed_format(cables))
        return size + sum(1 + f.max for f in self.fields if f.is_bytes)

    @property
    def sized_by_build(self) -> bool:
        """Whether the payload's length depends on the build's cable count."""
        return any(f.symbolic for f in self.fields)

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
    enum_docs: dict[str, dict[str, str]] = field(default_factory=dict)  # per enum: "" for the enum, then per value
    history: dict[int, str] = field(default_factory=dict)  # what each protocol version changed
    limits: dict[str, "Limit"] = field(default_factory=dict)  # the firmware's limits and defaults, by name


@dataclass(frozen=True)
class Limit:
    """One of the firmware's limits or defaults ([limits] of the schema): an integer in the firmware's units."""
    value: int
    unit: str
    doc: str


def load(path: Path = SCHEMA_PATH) -> Schema:
    raw = path.read_bytes()
    doc = tomllib.loads(raw.decode())
    messages = []
    ids = set()
    for m in doc["message"]:
        fields = []
        for f in m["fields"]:
            count = f.get("count", 1)
            if isinstance(count, str) and count not in SYMBOLIC_COUNTS:
                raise ValueError(f"{path}: message {m['name']}: field {f['name']}: count must be a number or one of "
                                 f"{', '.join(SYMBOLIC_COUNTS)}")
            fields.append(Field(f["name"], f["type"], count if isinstance(count, str) else int(count),
                                int(f.get("max", 0)), f.get("unit", ""), f.get("doc", ""), f.get("enum", "")))
        fields = tuple(fields)
        if any(f.symbolic for f in fields) and any(f.is_bytes for f in fields):
            raise ValueError(f"{path}: message {m['name']}: a message sized by the build has no bytes field (its "
                             "length tells the host the build's cable count)")
        for k, f in enumerate(fields):
            if f.enum and f.enum not in doc["enums"]:
                raise ValueError(f"{path}: message {m['name']}: field {f.name} names an unknown enum {f.enum}")
            if f.type not in TYPES and f.type != "bytes":
                raise ValueError(f"{path}: message {m['name']}: unknown field type {f.type}")
            if f.is_bytes and (k != len(fields) - 1 or not 0 < f.max <= 255):
                raise ValueError(f"{path}: message {m['name']}: a bytes field must be last, with 1 <= max <= 255")
        if m["id"] in ids or not 0 < m["id"] < 256:
            raise ValueError(f"{path}: message {m['name']}: id {m['id']} repeated or out of range")
        ids.add(m["id"])
        messages.append(Message(m["name"], int(m["id"]), m["from"], bool(m.get("reliable", False)), fields,
                                m.get("doc", "")))
    enums, enum_docs = {}, {}
    for name, table in doc["enums"].items():
        # a value is N or { value = N, doc = "..." }; the key `doc` describes the enum itself
        enums[name] = {k: int(v["value"] if isinstance(v, dict) else v) for k, v in table.items() if k != "doc"}
        enum_docs[name] = {"": table.get("doc", ""), **{k: v.get("doc", "") if isinstance(v, dict) else ""
                                                        for k, v in table.items() if k != "doc"}}
    # the hash covers the file's bytes: any change to the definition, comments included, is a new schema
    baud = doc.get("link_baud")
    if not isinstance(baud, int) or baud <= 0:
        raise ValueError(f"{path}: link_baud must be a positive integer (the serial line rate)")
    history = {int(k): str(v) for k, v in doc.get("protocol_history", {}).items()}
    limits = {}
    for name, entry in doc.get("limits", {}).items():
        if not isinstance(entry, dict) or not isinstance(entry.get("value"), int) or not -2**31 <= entry["value"] < 2**31:
            raise ValueError(f"{path}: limits.{name} must be {{ value = N, unit, doc }} with a 32-bit integer N")
        limits[name] = Limit(entry["value"], entry.get("unit", ""), entry.get("doc", ""))
    return Schema(int(doc["protocol_version"]), zlib.crc32(raw), enums, tuple(messages), baud, enum_docs, history,
                  limits)
