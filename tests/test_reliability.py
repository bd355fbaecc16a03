"""Reliability of weight uploads: damaged or disordered uploads are refused with the old model kept, and a power
cut at any write step of an upload (clean or torn) leaves a board that boots a valid model."""

from __future__ import annotations

import struct
import subprocess
import zlib

import pytest

from host import protocol_messages as pm
from host import weights_blob as wb
from host.commands import upload_weights
from host.firmware import ROOT
from host.link import Link, LinkError
from host.sitl import Sitl

BLOB_A = ROOT / "models" / "lstm32-weights" / "weights.bin"
BLOB_B = ROOT / "firmware" / "weights" / "weights.bin"


def _resealed(blob: bytes, offset: int, fmt: str, value) -> bytes:
    """blob with one header field changed and its CRC made right again, so only that field is wrong."""
    b = bytearray(blob[:-4])
    struct.pack_into(fmt, b, offset, value)
    return bytes(b) + struct.pack("<I", zlib.crc32(b))


@pytest.mark.parametrize("torn", [False, True])
def test_a_power_cut_at_every_flash_write_of_an_upload_boots_a_valid_model(program, torn):
    args = [str(program), "powercut", str(BLOB_A), str(BLOB_B)] + (["--torn"] if torn else [])
    r = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    a, b = wb.check(BLOB_A.read_bytes()).model_id.hex(), wb.check(BLOB_B.read_bytes()).model_id.hex()
    rows = [line.split() for line in r.stdout.splitlines()]
    booted = [row[2] for row in rows]
    assert set(booted) <= {a, b}  # never the compiled-in fallback, never a half-written model
    switch = booted.index(b)
    assert all(m == a for m in booted[:switch]) and all(m == b for m in booted[switch:])
    full = int(rows[-1][1])  # the writes a complete upload takes
    assert full > 200 and len(rows) >= full  # every step was cut once
    assert int(rows[switch][0]) >= full - (1 if not torn else 0)  # B only once its activation word is written


def _damaged_cases(blob: bytes) -> dict[str, bytes]:
    info = wb.check(blob)
    offsets = wb.header_offsets()
    return {
        "truncated": blob[: len(blob) // 2],
        "wrong version": _resealed(blob, offsets["format_version"], "<H", 99),
        "wrong shape": _resealed(blob, offsets["hidden"], "<H", 48 if info.hidden != 48 else 40),
    }


def test_damaged_and_disordered_uploads_are_refused_and_the_old_model_stays(program):
    blob = BLOB_A.read_bytes()
    with Sitl(program) as sitl, Link(sitl.port) as link:
        before = link.handshake().model_id
        for name, bad in _damaged_cases(blob).items():
            with pytest.raises(LinkError, match="bad_upload"):
                upload_weights(link, bad, check_first=False)
            assert link.handshake().model_id == before, name
        # out of order: the second chunk first
        link.request(pm.UploadBegin(size=len(blob), crc32=zlib.crc32(blob)))
        assert link.request(pm.UploadChunk(offset=200, data=blob[200:400]), check=False) == pm.Status.BAD_UPLOAD
        # a chunk sent twice after the next one went in (not a retransmission the link layer absorbs)
        link.request(pm.UploadBegin(size=len(blob), crc32=zlib.crc32(blob)))
        link.request(pm.UploadChunk(offset=0, data=blob[:200]))
        link.request(pm.UploadChunk(offset=200, data=blob[200:400]))
        assert link.request(pm.UploadChunk(offset=0, data=blob[:200]), check=False) == pm.Status.BAD_UPLOAD
        assert link.request(pm.UploadCommit(), check=False) == pm.Status.BAD_UPLOAD
        assert link.request(pm.UploadActivate(), check=False) == pm.Status.BAD_UPLOAD
        assert link.handshake().model_id == before
        # and a good upload still goes through afterwards
        info = upload_weights(link, blob)
        assert bytes(link.handshake().model_id) == info.model_id
