"""Reliability of weight uploads: damaged or disordered uploads are refused with the old model kept, a power
cut at any write step of an upload (clean or torn) leaves a board that boots a valid model, and every boot
reports what its weight slots hold: the model it runs, and a slot it refused, found damaged or cut short."""

from __future__ import annotations

import struct
import subprocess
import zlib

import pytest

from host.protocol import messages as pm
from host.fixedpoint import blob as wb
from host.protocol.commands import upload_weights
from host.firmware.pio import ROOT
from host.protocol.link import Link, LinkError, slot_report
from host.firmware.sitl import Sitl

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
    # the boot's slot report: A uploaded into slot 0 of a fresh board, B into slot 1
    slots = [(pm.Slot(int(row[4])), pm.Slot(int(row[5]))) for row in rows]
    assert all(s0 == pm.Slot.RUNNING for s0, _ in slots[:switch])
    assert all(s == (pm.Slot.VALID, pm.Slot.RUNNING) for s in slots[switch:])
    # before the switch B's slot goes erased -> data without a header -> written but never activated, in order
    b_states = [s1 for _, s1 in slots[:switch]]
    order = [pm.Slot.EMPTY, pm.Slot.INTERRUPTED, pm.Slot.UNACTIVATED]
    assert b_states == sorted(b_states, key=order.index)
    assert b_states.count(pm.Slot.INTERRUPTED) > 150 and pm.Slot.UNACTIVATED in b_states


@pytest.mark.parametrize("b_blob, booted, report", [
    ("valid", ["b", "a"], [(pm.Slot.VALID, pm.Slot.RUNNING), (pm.Slot.RUNNING, pm.Slot.DAMAGED)]),
    ("wrong version", ["a", "a"], [(pm.Slot.RUNNING, pm.Slot.REJECTED), (pm.Slot.RUNNING, pm.Slot.DAMAGED)]),
])
def test_a_refused_or_damaged_slot_is_reported_and_the_older_model_runs(program, tmp_path, b_blob, booted, report):
    blob_b = BLOB_B.read_bytes()
    if b_blob != "valid":
        blob_b = _damaged_cases(blob_b)[b_blob]
    path = tmp_path / "b.bin"
    path.write_bytes(blob_b)
    r = subprocess.run([str(program), "slots", str(BLOB_A), str(path)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    ids = {"a": wb.check(BLOB_A.read_bytes()).model_id.hex(), "b": wb.check(BLOB_B.read_bytes()).model_id.hex()}
    rows = [line.split() for line in r.stdout.splitlines()]
    assert [row[0] for row in rows] == ["stored", "flipped"]
    assert [row[1] for row in rows] == [ids[m] for m in booted]
    assert [(pm.Slot(int(row[3])), pm.Slot(int(row[4]))) for row in rows] == report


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


def test_the_handshake_reports_the_slots_across_an_upload_cut_short(program, tmp_path):
    blob = BLOB_A.read_bytes()
    flash = tmp_path / "flash.bin"
    with Sitl(program, flash=flash) as sitl, Link(sitl.port) as link:
        assert list(link.handshake().weight_slots) == [pm.Slot.EMPTY, pm.Slot.EMPTY]  # the compiled-in model
        upload_weights(link, blob)
        assert list(link.handshake().weight_slots) == [pm.Slot.RUNNING, pm.Slot.EMPTY]
        link.request(pm.UploadBegin(size=len(blob), crc32=zlib.crc32(blob)))
        link.request(pm.UploadChunk(offset=0, data=blob[:200]))  # and then the host goes away
    with Sitl(program, flash=flash) as sitl, Link(sitl.port) as link:
        hello = link.handshake()
        assert list(hello.weight_slots) == [pm.Slot.RUNNING, pm.Slot.INTERRUPTED]
        assert bytes(hello.model_id) == wb.check(blob).model_id
    # the line every --port command prints on stderr for such a board
    assert slot_report(hello) == "weight slot 1: an upload cut short; running slot 0's model"
