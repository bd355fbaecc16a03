"""The versioned weight blob the firmware loads (upload or compiled in): its layout, packing, checking and C++ header.

The layout is defined here once; host/firmware/codegen.py turns it into firmware/lib/core/generated/blob_layout.h,
so the C++ parser reads the same offsets. All fields are little-endian; every array section starts 8-byte aligned.
Version 3 (a 128-byte header) carries the model's training region, which versions 1 and 2 lack; version 4 adds the
deadband head and the tension band at the payload's end, and names the training robot in its last 8 header bytes
(zero in blobs from before: unknown). Older versions are refused: re-export them.
The header's per-cable and per-face fields are sized by the blob's cable count (its `inputs`, at a fixed offset):
a three-cable blob is laid out exactly as before counts became a property of the robot; a firmware build, whose
count is fixed at compile time, refuses a blob of another.
"""

from __future__ import annotations

import hashlib
import struct
import zlib
from dataclasses import dataclass

import numpy as np

from host.fixedpoint import spec as fx
from host.limits import SAMPLE_RATE_HZ

MAGIC = b"TCLW"
# 2: model_rate_hz in the header; 3: the training region's bounds, a 128-byte header; 4: the deadband head (its
# weights, floor and ceiling) and the trained tension band per cable
FORMAT_VERSION = 4
ALIGN = 8
# Every count's header starts with these fields, at the same offsets: a reader learns the cable count (inputs)
# before the rest of the header, whose per-cable and per-face fields it sizes
PREFIX = struct.Struct("<4sHHHHHH")  # magic, format_version, header_bytes, hidden, inputs, head, outputs


def header_fields(cables: int = fx.INPUTS) -> tuple:
    """The header's fields in order, with their struct codes, for a model of `cables` cables."""
    faces = fx.region_faces(cables)
    return (("magic", "4s"), ("format_version", "H"), ("header_bytes", "H"), ("hidden", "H"), ("inputs", "H"),
            ("head", "H"), ("outputs", "H"), ("cell_frac", "B"), ("head_frac", "B"), ("lut_bits", "B"),
            ("sigmoid_range_log2", "B"), ("tanh_range_log2", "B"), ("z_frac", "B"), ("x_frac", "B"),
            ("reserved0", "B"), ("payload_bytes", "I"), ("model_rate_hz", "I"), ("model_id", "16s"),
            ("lambda_mN", f"{cables}i"), ("reserved2", "I"),
            # the region the training data covered (host.data.region faces): the controller never leaves it
            ("region_lo_nm", f"{faces}i"), ("region_hi_nm", f"{faces}i"),
            # the robot the model was trained on (host.plant.robot_id; zero: unknown): the host's check that a
            # model meets its own robot; the firmware does not read it
            ("robot_id", "8s"))


def header_struct(cables: int = fx.INPUTS) -> struct.Struct:
    return struct.Struct("<" + "".join(code for _, code in header_fields(cables)))


def header_bytes(cables: int = fx.INPUTS) -> int:
    """The header's size for `cables` cables, 8-byte aligned (zero padding after robot_id): 128 for three."""
    return _aligned(header_struct(cables).size)


HEADER = header_struct()  # the three-cable header
HEADER_BYTES = 128


def header_offsets(cables: int = fx.INPUTS) -> dict[str, int]:
    """Byte offset of every header field."""
    out, fmt = {}, "<"
    for name, code in header_fields(cables):
        out[name] = struct.calcsize(fmt)
        fmt += code
    return out

# (name, C type, element count as a function of H and the cable count n): the payload sections in order
SECTIONS = (
    ("in_offset_nm", "int32_t", lambda h, n: n),
    ("in_mult", "int32_t", lambda h, n: n),
    ("in_shift", "uint8_t", lambda h, n: n),
    ("w_ih", "int16_t", lambda h, n: 4 * h * n),
    ("w_hh", "int16_t", lambda h, n: 4 * h * h),
    ("lstm_frac", "uint8_t", lambda h, n: 4 * h),
    ("lstm_bias", "int64_t", lambda h, n: 4 * h),
    ("fc1_w", "int16_t", lambda h, n: fx.HEAD * h),
    ("fc1_frac", "uint8_t", lambda h, n: fx.HEAD),
    ("fc1_bias", "int64_t", lambda h, n: fx.HEAD),
    ("fc2_w", "int16_t", lambda h, n: n * fx.HEAD),
    ("fc2_frac", "uint8_t", lambda h, n: n),
    ("fc2_bias", "int64_t", lambda h, n: n),
    ("out_offset_mN", "int32_t", lambda h, n: n),
    ("out_mult", "int32_t", lambda h, n: n),
    ("out_shift", "uint8_t", lambda h, n: n),
    ("lam_w", "int16_t", lambda h, n: n * fx.HEAD),
    ("lam_shift", "uint8_t", lambda h, n: n),
    ("lam_bias", "int64_t", lambda h, n: n),
    ("lam_floor_mN", "int32_t", lambda h, n: n),
    ("lam_ceil_mN", "int32_t", lambda h, n: n),
    ("band_lo_mN", "int32_t", lambda h, n: n),
    ("band_hi_mN", "int32_t", lambda h, n: n),
)
NUMPY_TYPE = {"int16_t": "<i2", "int32_t": "<i4", "int64_t": "<i8", "uint8_t": "u1"}
assert tuple(name for name, _, _ in SECTIONS) == fx.QuantizedLSTM.FIELDS


class BlobError(ValueError):
    """A weight blob that must not be loaded; the message says why in one line."""


def _aligned(n: int) -> int:
    return (n + ALIGN - 1) // ALIGN * ALIGN


assert header_bytes(3) == HEADER_BYTES == HEADER.size  # the three-cable blob is the one from before cable counts


def layout(hidden: int, cables: int = fx.INPUTS) -> list[tuple[str, str, int, int]]:
    """(name, C type, count, byte offset from the blob start) of every payload section, for `hidden` units."""
    out, offset = [], header_bytes(cables)
    for name, ctype, count in SECTIONS:
        n = count(hidden, cables)
        out.append((name, ctype, n, offset))
        offset = _aligned(offset + n * np.dtype(NUMPY_TYPE[ctype]).itemsize)
    return out


def payload_bytes(hidden: int, cables: int = fx.INPUTS) -> int:
    name, ctype, n, offset = layout(hidden, cables)[-1]
    return _aligned(offset + n * np.dtype(NUMPY_TYPE[ctype]).itemsize) - header_bytes(cables)


def blob_bytes(hidden: int, cables: int = fx.INPUTS) -> int:
    """Total size: header, payload and the CRC32 trailer."""
    return header_bytes(cables) + payload_bytes(hidden, cables) + 4


def _limits(ctype: str) -> tuple[int, int]:
    info = np.iinfo(np.dtype(NUMPY_TYPE[ctype]))
    return int(info.min), int(info.max)


def pack(q: fx.QuantizedLSTM, robot_id: bytes = bytes(8)) -> bytes:
    """The blob of a quantized model; every value is range-checked against its C type. robot_id: the training
    robot's (host.plant.robot_id), all zero when unknown."""
    if len(robot_id) != 8:
        raise BlobError(f"a robot id is 8 bytes, not {len(robot_id)}")
    h, n_cables = q.hidden, q.cables
    if n_cables not in fx.FIRMWARE_CABLES:
        raise BlobError(f"a model of {n_cables} cables: a firmware build drives {fx.FIRMWARE_CABLES[0]} to "
                        f"{fx.FIRMWARE_CABLES[-1]}")
    size = header_bytes(n_cables)
    header = header_struct(n_cables).pack(
        MAGIC, FORMAT_VERSION, size, h, n_cables, fx.HEAD, n_cables, q.cell_frac, q.head_frac, fx.LUT_BITS,
        fx.SIGMOID_RANGE_LOG2, fx.TANH_RANGE_LOG2, fx.Z_FRAC, fx.X_FRAC, 0, payload_bytes(h, n_cables),
        int(q.model_rate_hz), q.model_id, *[int(v) for v in q.lambda_mN], 0, *[int(v) for v in q.region_lo_nm],
        *[int(v) for v in q.region_hi_nm], bytes(robot_id))
    buf = bytearray(header) + bytearray(size - len(header)) + bytearray(payload_bytes(h, n_cables))
    arrays = q.arrays()
    for name, ctype, n, offset in layout(h, n_cables):
        values = np.asarray(arrays[name]).reshape(-1)
        if values.size != n:
            raise BlobError(f"section {name} has {values.size} values, the layout wants {n}")
        lo, hi = _limits(ctype)
        if values.min() < lo or values.max() > hi:
            raise BlobError(f"section {name} does not fit {ctype}")
        raw = values.astype(NUMPY_TYPE[ctype]).tobytes()
        buf[offset:offset + len(raw)] = raw
    return bytes(buf) + struct.pack("<I", zlib.crc32(buf))


@dataclass
class BlobInfo:
    hidden: int
    model_id: bytes
    lambda_mN: list[int]
    size: int
    crc32: int
    model_rate_hz: int
    cell_frac: int
    head_frac: int
    region_lo_nm: list[int] = None
    region_hi_nm: list[int] = None
    robot_id: bytes = bytes(8)  # the training robot's (host.plant.robot_id); all zero: unknown
    cables: int = fx.INPUTS  # the commands in and tensions out: the firmware build it needs

    def region(self) -> dict | None:
        """The host.data.region dict of the blob's bounds; None when unbounded (a model that carried none)."""
        return region_from_bounds(self.region_lo_nm, self.region_hi_nm)


def region_from_bounds(lo_nm, hi_nm) -> dict | None:
    """A host.data.region dict from int32 bounds (a blob's or a board's hello_reply); None when every face is unbounded."""
    from host.data import region as R

    lo, hi = [int(v) for v in lo_nm], [int(v) for v in hi_nm]
    if all(v == R.UNBOUNDED[0] for v in lo) and all(v == R.UNBOUNDED[1] for v in hi):
        return None
    cables = next(n for n in range(1, 2 * len(lo) + 2) if len(R.directions(n)) == len(lo))
    return {"directions": R.directions(cables).tolist(), "lo_nm": lo, "hi_nm": hi}


def check(blob: bytes, cables: int | None = None) -> BlobInfo:
    """Validate a blob as the firmware does (same checks, same order); raises BlobError. `cables`: the count of the
    build it is for (a firmware build's is fixed at compile time), None for any a build can take."""
    if len(blob) < PREFIX.size + 4:
        raise BlobError(f"weight blob too short: {len(blob)} bytes")
    magic, version, size, hidden, inputs, head, outputs = PREFIX.unpack_from(blob)
    if magic != MAGIC:
        raise BlobError("not a weight blob (bad magic)")
    if version != FORMAT_VERSION:  # before the rest of the header: an older one is laid out differently
        raise BlobError(f"weight blob format version {version}, this build reads version {FORMAT_VERSION}; "
                        "re-export it with `host export-weights`")
    if cables is not None and inputs != cables:  # the cable count first: it sizes the rest of the header
        raise BlobError(f"the weights drive {inputs} cables, the firmware {cables}: build it with "
                        f"-DTC_CABLES={inputs}, or export a model of {cables}")
    shape = (f"unsupported model shape: LSTM-{hidden}, {inputs} inputs, FC-{head}, {outputs} outputs "
             f"(supported: LSTM-{'/'.join(map(str, fx.SUPPORTED_HIDDEN))}, {fx.FIRMWARE_CABLES[0]} to "
             f"{fx.FIRMWARE_CABLES[-1]} inputs, FC-32, an output per input)")
    if inputs not in fx.FIRMWARE_CABLES:
        raise BlobError(shape)
    if len(blob) < header_bytes(inputs) + 4:
        raise BlobError(f"weight blob too short: {len(blob)} bytes")
    if size != header_bytes(inputs):
        raise BlobError(f"weight blob header of {size} bytes, expected {header_bytes(inputs)}")
    if hidden not in fx.SUPPORTED_HIDDEN or (head, outputs) != (fx.HEAD, inputs):
        raise BlobError(shape)
    fields = header_struct(inputs).unpack_from(blob)
    (cell_frac, head_frac, lut_bits, sig_range, tanh_range, z_frac, x_frac, _, payload, model_rate,
     mid) = fields[7:18]
    lambdas = list(fields[18:18 + inputs])
    faces = fx.region_faces(inputs)
    first = 18 + inputs + 1
    region_lo, region_hi = list(fields[first:first + faces]), list(fields[first + faces:first + 2 * faces])
    if (lut_bits, sig_range, tanh_range, z_frac, x_frac) != (fx.LUT_BITS, fx.SIGMOID_RANGE_LOG2, fx.TANH_RANGE_LOG2,
                                                             fx.Z_FRAC, fx.X_FRAC):
        raise BlobError("weight blob made for other activation tables or number formats")
    if not fx.CELL_FRAC_RANGE[0] <= cell_frac <= fx.CELL_FRAC_RANGE[1] or head_frac > fx.Q15:
        raise BlobError(f"weight blob has invalid formats (cell {cell_frac}, head {head_frac} fractional bits)")
    if not 1 <= model_rate <= SAMPLE_RATE_HZ:
        raise BlobError(f"weight blob has an invalid model rate of {model_rate} Hz")
    if any(a > b for a, b in zip(region_lo, region_hi)):
        raise BlobError("weight blob has a malformed region (a face's lower bound above its upper bound)")
    if payload != payload_bytes(hidden, inputs) or len(blob) != blob_bytes(hidden, inputs):
        raise BlobError(f"weight blob of {len(blob)} bytes, LSTM-{hidden} needs {blob_bytes(hidden, inputs)}")
    stored = struct.unpack_from("<I", blob, len(blob) - 4)[0]
    actual = zlib.crc32(blob[:-4])
    if stored != actual:
        raise BlobError(f"weight blob CRC mismatch (stored {stored:08x}, computed {actual:08x})")
    sections = {name: np.frombuffer(blob, NUMPY_TYPE[ctype], n, offset).astype(np.int64)
                for name, ctype, n, offset in layout(hidden, inputs) if name.startswith(("lam_", "band_"))}
    shift = sections["lam_shift"]
    if (np.any(sections["lam_floor_mN"] < 0) or np.any(sections["lam_floor_mN"] > sections["lam_ceil_mN"])
            or np.any(sections["band_lo_mN"] > sections["band_hi_mN"]) or shift.min() < 1 or shift.max() > 62):
        raise BlobError("weight blob has a malformed deadband or tension band")
    return BlobInfo(hidden, mid, lambdas, len(blob), stored, model_rate, cell_frac, head_frac, region_lo,
                    region_hi, bytes(fields[-1]), inputs)


def unpack(blob: bytes) -> fx.QuantizedLSTM:
    """The quantized model in a valid blob."""
    info = check(blob)
    arrays = {name: np.frombuffer(blob, NUMPY_TYPE[ctype], n, offset).astype(np.int64)
              for name, ctype, n, offset in layout(info.hidden, info.cables)}
    h, n = info.hidden, info.cables
    arrays["w_ih"] = arrays["w_ih"].reshape(4 * h, n)
    arrays["w_hh"] = arrays["w_hh"].reshape(4 * h, h)
    arrays["fc1_w"] = arrays["fc1_w"].reshape(fx.HEAD, h)
    arrays["fc2_w"] = arrays["fc2_w"].reshape(n, fx.HEAD)
    arrays["lam_w"] = arrays["lam_w"].reshape(n, fx.HEAD)
    return fx.QuantizedLSTM(h, info.cell_frac, info.head_frac, info.lambda_mN, info.model_id, info.model_rate_hz,
                            info.region_lo_nm, info.region_hi_nm, **arrays)


def header_text(blob: bytes, summary: dict) -> str:
    """A C++ header holding the blob as compiled-in default weights, with a readable summary above it."""
    info = check(blob)
    lines = ["// Generated by `host export-weights`: compiled-in default weights. Do not edit; re-export instead.",
             "#pragma once", "", "#include <stddef.h>", "#include <stdint.h>", ""]
    lines += [f"// {k}: {v}" for k, v in summary.items()]
    lines += ["", "namespace tc {", "",
              f"constexpr int kDefaultWeightsHidden = {info.hidden};",
              f"constexpr int kDefaultWeightsCables = {info.cables};",
              f"constexpr size_t kDefaultWeightsSize = {len(blob)};",
              f"constexpr uint32_t kDefaultWeightsCrc = 0x{info.crc32:08x}u;",
              f"alignas({ALIGN}) inline const uint8_t kDefaultWeights[{len(blob)}] = {{"]
    for k in range(0, len(blob), 20):
        lines.append("    " + ", ".join(f"0x{b:02x}" for b in blob[k:k + 20]) + ",")
    lines += ["};", "", "}  // namespace tc", ""]
    return "\n".join(lines)


def digest(blob: bytes) -> str:
    return hashlib.sha256(blob).hexdigest()[:16]
