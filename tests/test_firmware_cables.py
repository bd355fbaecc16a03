"""A six-cable firmware build (two segments, -DTC_CABLES=6) against the Python specification, and the cable count
checked where blobs, replays and frames meet a build of another count."""

import subprocess

import numpy as np
import pytest

from host.firmware.pio import build
from host.fixedpoint import blob as wb
from host.fixedpoint.export import export
from host.protocol import messages as pm
from tests.conftest import collected
from tests.test_firmware import TICKS, _compare, _replay


@pytest.fixture(scope="module")
def program6(tmp_path_factory):
    return build("native", build_dir=tmp_path_factory.mktemp("b6"), defines={"TC_CABLES": 6})


@pytest.fixture(scope="module")
def recording6(tmp_path_factory):
    return collected(tmp_path_factory, "fw6", TICKS / 100.0, seed=4, robot_config="two-segment")


@pytest.fixture(scope="module")
def lstm64_6(recording6, tmp_path_factory):
    """The committed two-segment LSTM-64, calibrated on this recording."""
    out = tmp_path_factory.mktemp("w64x6")
    export("models/two-segment/lstm64.pt", out, str(recording6))
    return out / "weights.bin"


def test_six_cable_pipeline_is_bit_exact_over_100k_ticks(recording6, program6, lstm64_6, tmp_path):
    replay, q = _replay(recording6, lstm64_6, TICKS, lambda_mN=[500] * 6)
    assert replay.cables == 6 and q.cables == 6
    ref = _compare(program6, lstm64_6, replay, q, tmp_path)
    # every part acted on every cable: the controller moved each one, hit its rate limit, and the model tracked
    offset = ref["command_nm"] - replay.setpoints_nm
    assert np.all(np.abs(offset).max(axis=0) > 200_000)
    assert (np.abs(np.diff(offset, axis=0)) == replay.control["max_step_nm"]).sum() > 100
    follow = ~replay.compliant
    follow[:1000] = False
    assert np.all(np.abs(ref["f_int_mN"] - ref["tension_mN"])[follow].mean(axis=0) < 1500)  # mN: the model predicts


def test_the_models_own_deadband_is_bit_exact_on_six_cables(recording6, program6, lstm64_6, tmp_path):
    replay, q = _replay(recording6, lstm64_6, 20_000, lambda_mN=[0] * 6, tare=True, model_divider=10,
                        samples_per_tick=20)
    assert q.adaptive
    ref = _compare(program6, lstm64_6, replay, q, tmp_path)
    assert len(np.unique(ref["lambda_mN"][:, 3])) > 10  # the deadband followed the model tick by tick


def test_a_build_refuses_a_blob_of_another_cable_count_in_one_line(program, program6, lstm64_6):
    for prog, blob, words in ((program6, "firmware/weights/weights.bin", "the weights drive 3 cables, this build 6"),
                              (program, str(lstm64_6), "the weights drive 6 cables, this build 3")):
        result = subprocess.run([str(prog), "check", blob], capture_output=True, text=True)
        lines = result.stderr.strip().splitlines()
        assert result.returncode != 0 and len(lines) == 1 and words in lines[0], result.stderr
    with pytest.raises(wb.BlobError, match="the weights drive 6 cables, the firmware 3"):
        wb.check(lstm64_6.read_bytes(), cables=3)
    assert wb.check(lstm64_6.read_bytes(), cables=6).cables == 6


def test_the_six_cable_build_says_its_count_and_sizes_its_frames(program6, program, lstm64_6):
    """The handshake of each build reports its count; frames are sized by it and decode without being told."""
    info = subprocess.run([str(program), "info"], capture_output=True, text=True, check=True).stdout
    assert "cables 3, deadband" in info, info
    checked = subprocess.run([str(program6), "check", str(lstm64_6)], capture_output=True, text=True, check=True)
    assert "cables 6, deadband" in checked.stdout and len(checked.stdout.split("mN")[0].split("deadband")[1].split()) == 6
    # its compiled-in weights are the three-cable default: refused in one line, so the board boots without a model
    default = subprocess.run([str(program6), "info"], capture_output=True, text=True)
    assert default.returncode != 0 and "the default weights drive 3 cables, this build 6" in default.stderr
    t = pm.Telemetry(command_nm=tuple(range(6)), position_nm=(0,) * 6, tension_mN=(1,) * 6, f_int_mN=(2,) * 6,
                     f_ext_mN=(3,) * 6, gauge_q2=(4,) * 6)
    assert len(t.pack()) == 18 + 22 * 6 and pm.Telemetry.unpack(t.pack()) == t
    with pytest.raises(pm.MessageError):
        pm.Telemetry(command_nm=(0,) * 6).pack()  # the other per-cable fields still hold three


def test_six_cable_telemetry_is_decimated_to_fit_the_link():
    from host.protocol import framing
    from host.protocol.commands import params_message, telemetry_divider_for, telemetry_frame_bytes

    worst = pm.Telemetry(tick=2 ** 32 - 1, command_nm=(-1,) * 6, position_nm=(-1,) * 6, tension_mN=(-1,) * 6,
                         f_int_mN=(-1,) * 6, f_ext_mN=(-1,) * 6, gauge_q2=(65535,) * 6)
    assert len(framing.encode(pm.Telemetry.ID, 0, worst.pack())) <= telemetry_frame_bytes(6) == 156
    assert telemetry_frame_bytes(3) == 90
    assert [telemetry_divider_for(r, 3) for r in (100, 1000)] == [1, 1]  # three cables: every frame, as before
    assert [telemetry_divider_for(r, 6) for r in (100, 500, 1000)] == [1, 1, 2]
    assert params_message(1000, [14.5] * 6).telemetry_divider == 2
    assert params_message(1000, [14.5] * 3).telemetry_divider == 1


def test_a_handshake_of_another_protocol_is_still_named():
    import struct

    from host.protocol.framing import Frame
    from host.protocol.link import Link

    with Link("loop://") as link:
        link._dispatch(Frame(pm.HelloReply.ID, 0, struct.pack("<HI", 7, 0xC7EB43C3) + bytes(131)))
        assert link.hello.protocol_version == 7 and link.hello.schema_hash == 0xC7EB43C3


def test_one_value_for_every_cable_or_one_per_cable():
    from host.cli.common import UserError, _home, for_cables

    assert for_cables(_home("14.5"), 6, "--home") == (14.5,) * 6
    assert for_cables(_home("1,2,3,4,5,6"), 6, "--home") == (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
    with pytest.raises(UserError, match="--home gives 3 values; this robot has 6 cables"):
        for_cables(_home("1,2,3"), 6, "--home")


def test_export_weights_firmware_writes_where_the_builds_of_the_models_count_look(tmp_path, monkeypatch, capsys):
    """--firmware puts a six-cable model where the six-cable builds compile it in, not into the three-cable builds'
    folder (which then booted with no model); an --out of another count's folder is one line. The folders are
    stand-ins here, so that a failing run cannot overwrite the tracked weights."""
    from pathlib import Path

    from host.cli import main

    root = Path(__file__).resolve().parents[1]
    folders = {3: tmp_path / "three", 6: tmp_path / "six"}
    for folder in folders.values():
        folder.mkdir()
    monkeypatch.setattr("host.firmware.pio.compiled_weights_dir", lambda cables=3: folders[cables])
    monkeypatch.setattr("host.fixedpoint.export.DEFAULT_OUT", folders[3])
    six, three = root / "models" / "two-segment" / "lstm64.pt", root / "models" / "lstm64.pt"
    assert main(["export-weights", str(six), "--firmware", "--no-eval"]) == 0
    assert (folders[6] / "weights.bin").read_bytes() == (root / "models" / "two-segment" / "weights.bin").read_bytes()
    assert not any(folders[3].iterdir())
    assert main(["export-weights", str(three), "--firmware", "--no-eval"]) == 0
    assert (folders[3] / "weights.bin").read_bytes() == (root / "firmware" / "weights" / "weights.bin").read_bytes()
    capsys.readouterr()
    for model, other in ((six, folders[3]), (three, folders[6])):
        before = {p.name: p.read_bytes() for p in other.iterdir()}
        assert main(["export-weights", str(model), "--out", str(other), "--no-eval"]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "holds the compiled-in model of the" in err, err
        assert {p.name: p.read_bytes() for p in other.iterdir()} == before
