"""No flash write under the controller, in paced SITL: every message that erases or programs flash (upload begin,
chunk, commit, activate, a parameter save) is refused with status busy in collect, compliant and hold mode, and the
flash is left untouched; in idle the same messages go through. The host says which mode to leave, in one line."""

from __future__ import annotations

import zlib
from pathlib import Path

import numpy as np
import pytest

from host.protocol import messages as pm
from host.protocol.commands import CHUNK, params_message, set_mode, upload_weights
from host.protocol.link import Link, LinkError
from host.firmware.sitl import Sitl

ROOT = Path(__file__).resolve().parent.parent
BLOB = (ROOT / "models" / "lstm32-weights" / "weights.bin").read_bytes()
RATE = 100
BUSY_MODES = ("collect", "compliant", "hold")


def _chunk(offset: int) -> pm.UploadChunk:
    return pm.UploadChunk(offset=offset, data=BLOB[offset:offset + CHUNK])


def _begin() -> pm.UploadBegin:
    return pm.UploadBegin(size=len(BLOB), crc32=zlib.crc32(BLOB))


def _upload_until(link: Link, stage: str) -> int:
    """In idle: an upload of BLOB up to (not including) `stage`; returns the offset of the next chunk."""
    if stage == "begin":
        return 0
    link.request(_begin())
    if stage == "chunk":
        link.request(_chunk(0))
        return CHUNK
    for offset in range(0, len(BLOB), CHUNK):
        link.request(_chunk(offset))
    if stage == "activate":
        link.request(pm.UploadCommit())
    return len(BLOB)


def _message(stage: str, home, offset: int):
    return {"begin": _begin(), "chunk": _chunk(offset), "commit": pm.UploadCommit(), "activate": pm.UploadActivate(),
            "save": params_message(RATE, home, save=True)}[stage]


def _written(flash: Path) -> tuple:
    """Changes whenever the firmware called erase or program: SITL rewrites its flash file (a new one, renamed into
    place) after every tick with a flash write, even an erase of a sector that was already blank."""
    st = flash.stat()
    return st.st_ino, st.st_mtime_ns, flash.read_bytes()


def _enter(link: Link, sitl: Sitl, mode: str) -> None:
    set_mode(link, mode)
    sitl.advance(2)
    assert link.telemetry_through(sitl.tick)[-1].mode == pm.Mode[mode.upper()]


@pytest.mark.parametrize("stage", ["begin", "chunk", "commit", "activate", "save"])
def test_flash_writes_are_refused_outside_idle_and_the_flash_stays_as_it_was(program, tmp_path, stage):
    flash = tmp_path / "flash.bin"
    with Sitl(program, rate_hz=RATE, paced=True, flash=flash) as sitl, Link(sitl.port) as link:
        sitl.attach(link)
        link.handshake()
        home = sitl.robot.home_cables()
        link.request(params_message(RATE, home, save=True))  # a home, stored: every mode can be entered
        offset = _upload_until(link, stage)
        sitl.advance(2)
        for mode in BUSY_MODES:
            _enter(link, sitl, mode)
            before = _written(flash)
            assert link.request(_message(stage, home, offset), check=False) == pm.Status.BUSY, mode
            sitl.advance(3)
            assert _written(flash) == before, mode  # nothing erased, nothing programmed
            assert link.handshake().mode == pm.Mode[mode.upper()]  # and the mode runs on
        # in idle the same message is taken and writes the flash
        _enter(link, sitl, "idle")
        before = _written(flash)
        assert link.request(_message(stage, home, offset), check=False) == pm.Status.OK
        sitl.advance(3)
        assert _written(flash)[:2] != before[:2]


def test_an_unsaved_parameter_change_is_allowed_while_compliant(program, tmp_path):
    flash = tmp_path / "flash.bin"
    with Sitl(program, rate_hz=RATE, paced=True, flash=flash) as sitl, Link(sitl.port) as link:
        sitl.attach(link)
        link.handshake()
        home = sitl.robot.home_cables()
        link.request(params_message(RATE, home, save=True))
        _enter(link, sitl, "compliant")
        before = _written(flash)
        assert link.request(params_message(RATE, home, beta_mm_s_N=3.0), check=False) == pm.Status.OK
        sitl.advance(3)
        assert _written(flash) == before


def test_the_host_names_the_mode_to_leave(program):
    with Sitl(program, rate_hz=RATE) as sitl, Link(sitl.port) as link:
        link.handshake()
        link.request(params_message(RATE, sitl.robot.home_cables()))
        set_mode(link, "compliant")
        with pytest.raises(LinkError, match=r"^the board is in compliant mode: switch it to idle \(host run idle "
                                            r"--port .*\) before uploading$"):
            upload_weights(link, BLOB)
        set_mode(link, "hold")
        with pytest.raises(LinkError, match="the board is in hold mode: switch it to idle .* before saving"):
            from host.protocol.commands import request

            request(link, params_message(RATE, sitl.robot.home_cables(), save=True), "saving the parameters")


def test_upload_weights_from_the_command_line_in_compliant_mode_is_one_line(program, capsys):
    from host.cli import main

    with Sitl(program, rate_hz=RATE) as sitl:
        with Link(sitl.port) as link:
            link.handshake()
            link.request(params_message(RATE, sitl.robot.home_cables()))
            set_mode(link, "compliant")
        capsys.readouterr()
        assert main(["upload-weights", str(ROOT / "models" / "lstm32-weights" / "weights.bin"),
                     "--port", sitl.port]) != 0
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "the board is in compliant mode: switch it to idle" in err, err
        with Link(sitl.port) as link:  # nothing changed: still compliant, still the compiled-in model
            hello = link.handshake()
            assert hello.mode == pm.Mode.COMPLIANT and hello.hidden == 64
            assert np.array(hello.weight_slots).tolist() == [pm.Slot.EMPTY, pm.Slot.EMPTY]
