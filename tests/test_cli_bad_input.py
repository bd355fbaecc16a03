"""Every command, given a bad port, a bad file or a bad parameter, prints one clear line and exits non-zero."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from host.cli import main

ROOT = Path(__file__).resolve().parents[1]

CASES = [
    (["collect", "--out", "/proc/forbidden/x", "--minutes", "1"], "cannot write"),
    (["collect", "--out", "r", "--port", "/nonexistent", "--minutes", "1"], "does not exist"),
    (["collect", "--out", "r", "--minutes", "-1"], "must be positive"),
    (["train", "--data", "/nonexistent", "--out", "m", "--lr", "inf"], "must be finite"),
    (["data", "export", "DIR", "--csv", "DIR/out.csv"], "inside the recording"),
    (["data", "export", "/nonexistent", "--csv", "new/deep/out.csv"], "is not a directory"),
    (["train", "--data", "/nonexistent", "--out", "m"], "is not a directory"),
    (["train", "--data", "JUNK", "--out", "m"], "is not a directory"),
    (["train", "--data", "/nonexistent", "--out", "m", "--epochs", "0"], "must be positive"),
    (["compare", "--data", "/nonexistent", "--json", "c.json"], "is not a directory"),
    (["export-onnx", "nope.pt", "--out", "m.onnx"], "does not exist"),
    (["export-onnx", "JUNK", "--out", "m.onnx"], "is not a model file"),
    (["export-weights", "JUNK"], "is not a model file"),
    (["sitl", "--rate", "7"], "must divide 20000"),
    (["qemu", "--rate", "7"], "must divide 20000"),
    (["fuzz"], "give --runs"),
    (["upload-weights", "JUNK", "--port", "/nonexistent"], "does not exist"),
    (["upload-weights", "JUNK", "--port", "sitl"], "weight blob too short"),
    (["run", "compliant", "--port", "/nonexistent"], "does not exist"),
    (["run", "compliant", "--port", "sitl", "--beta", "-1"], "must be positive"),
    (["monitor", "--port", "/nonexistent"], "does not exist"),
    (["doctor", "--port", "/nonexistent"], "does not exist"),
    (["doctor", "--port", "sitl", "--excursion", "5"], "at most 2 mm"),
    (["doctor", "--port", "sitl", "--json", "/proc/forbidden/x.json"], "cannot create output directory"),
    (["experiment", "impulse", "--rate", "7"], "whole number of simulation timesteps"),
    (["experiment", "impulse", "--weights", "/nonexistent"], "cannot read weights"),
    (["experiment", "impulse", "--weights", "JUNK"], "weight blob too short"),
    (["experiment", "insertion", "--lambda", "1,2"], "--lambda gives 2 values; this robot has 3 cables"),
    (["experiment", "insertion", "--lambda", ",".join(["1"] * 13)], "lambda must be A,B,C or one value"),
    (["experiment", "insertion", "--tube", "nowhere.toml"], "tube file 'nowhere.toml' does not exist"),
    (["experiment", "impulse", "--tube", "two-segment-s-tube"], "--tube is for the insertion experiment"),
    (["experiment", "insertion", "--lambda", "0"], "positive newtons"),
    (["experiment", "impulse", "--beta", "0"], "must be positive"),
    (["data", "info", "/nonexistent"], "is not a directory"),
    (["bench", "collect", "--hours", "0"], "must be positive"),
    (["bench", "train", "--data", "/nonexistent", "--reference", "nope.pt"], "is not a directory"),
    (["bench", "soak", "--rate", "7"], "must divide 20000"),
    (["bench", "firmware", "--json", "/proc/forbidden/x.json"], "cannot create output directory"),
    (["xbuild", "--json", "/proc/forbidden/x.json"], "cannot create output directory"),
    (["flash", "JUNK", "--env", "nucleo_f446re"], "is not a model file"),
    # issue 23: a negative seed and an overflowing length were tracebacks; every seed and duration is one typed option
    (["collect", "--out", "r", "--minutes", "0.1", "--seed", "-1"], "argument --seed: must be at least 0, not -1"),
    (["train", "--data", "/nonexistent", "--out", "m", "--seed", "-1"], "argument --seed: must be at least 0"),
    (["sitl", "--seed", "-1"], "argument --seed: must be at least 0, not -1"),
    (["experiment", "impulse", "--seed", "-3"], "argument --seed: must be at least 0"),
    (["compare", "--data", "/nonexistent", "--seed", "2.5"], "argument --seed: must be a whole number"),
    (["collect", "--out", "r", "--minutes", "1e308"], "argument --minutes: must be at most"),
    (["collect", "--out", "r", "--hours", "inf"], "argument --hours: must be finite"),
    (["train", "--data", "/nonexistent", "--out", "m", "--epochs", "1e9"], "argument --epochs: must be a whole number"),
    # issue 16's CLI surprises; BLOB is a weight blob, DIR a directory holding a file
    (["sitl", "--rate", "0"], "argument --rate: must divide 20000 Hz"),
    (["sitl", "--rate", "-5"], "argument --rate: must divide 20000 Hz"),
    (["sitl", "--rate", "fast"], "argument --rate: must be a whole number of Hz"),
    (["qemu", "--rate", "0"], "argument --rate: must divide 20000 Hz"),
    (["bench", "rest", "--rate", "0"], "--rate: must divide 20000 Hz (e.g. 100, 500, 1000), not 0"),
    (["experiment", "impulse", "--rate", "0"], "argument --rate: must be positive"),
    (["upload-weights", "DIR", "--port", "sitl"], "'DIR': it is a directory"),
    (["upload-weights", "BLOB", "--port", "/nonexistent"], "--port '/nonexistent' does not exist"),
    (["train", "--data", "/nonexistent", "--out", "/proc/m"], "--out '/proc/m.pt' cannot be written"),
    (["train", "--data", "/nonexistent", "--out", "m", "--resume"], "--resume: there is no checkpoint 'm.ckpt'"),
    (["train", "--data", "/nonexistent", "--out", "DIR"], "--out 'DIR' is a directory"),
    (["train", "--data", "/nonexistent", "--out", "m", "--resume", "--overwrite"], "--resume or --overwrite"),
    (["collect", "--out", "r", "--minutes", "1", "--band", "40,5"], "argument --band: tension band low end 40 N"),
    (["collect", "--out", "r", "--minutes", "1", "--band", "5,80"], "--band: tension band high end 80 N exceeds"),
    (["collect", "--out", "a/r", "--minutes", "1", "--port", "socket://127.0.0.1:1"], "cannot open port"),
    (["collect", "--out", "DIR", "--minutes", "1"], "holds other files and is not a recording"),
    (["collect", "--out", "DIR", "--minutes", "1", "--overwrite"], "holds other files and is not a recording"),
    (["export-weights", "BLOB"], "'BLOB' is a weight blob"),
    (["export-weights", "BLOB", "--out", "w"], "'BLOB' is a weight blob"),
    (["export-weights", "nope.pt"], "no model file 'nope.pt': it does not exist"),
    (["export-weights", "nope.pt", "--out", "w", "--firmware"], "not allowed with argument"),
    (["export-onnx", "BLOB", "--out", "m.onnx"], "'BLOB' is a weight blob"),
    (["flash", "BLOB", "--env", "nucleo_f446re"], "'BLOB' is a weight blob"),
    (["evaluate", "BLOB", "--suite"], "'BLOB' is a weight blob"),
    (["compare", "--data", "/nonexistent", "--json", "c.json", "--only", "XYZ"], "--only 'XYZ' names no row"),
    (["run", "collect", "--port", "sitl"], "invalid choice: 'collect'"),
    (["experiment", "impulse", "--weights", "DIR"], "'DIR': it is a directory"),
    # issue 23: unclear one-liners
    (["export-weights", "JUNK"], "is not a model file (host train writes them"),
    (["upload-weights", "TEXT.pt", "--port", "sitl"], "'TEXT.pt' is not a model file (host train writes them"),
    (["monitor", "--port", "socket://127.0.0.1:99999"], "with a TCP port from 1 to 65535"),
    (["monitor", "--port", "socket://nohost"], "write it as socket://HOST:PORT"),
    (["monitor", "--port", "sitl", "--baud", "1.5"], "argument --baud: must be a whole number, not '1.5'"),
    (["collect", "--out", "r", "--port", "sitl", "--travel", "-10,70", "--minutes", "1"],
     "travel must be MIN,MAX in mm with 0 <= MIN < MAX, not -10,70"),
    # issue 23: a missing port was found only after the output's folders had been made
    (["monitor", "--port", "/dev/ttyNOPE", "--record", "new/deep/x.mcap"], "--port '/dev/ttyNOPE' does not exist"),
    (["doctor", "--port", "/dev/ttyNOPE", "--json", "new2/d/x.json"], "--port '/dev/ttyNOPE' does not exist"),
    (["calibrate", "gauges", "--port", "/dev/ttyNOPE", "--json", "new3/x.json"], "does not exist"),
    (["tare", "--port", "/dev/ttyNOPE", "--json", "new4/x.json"], "does not exist"),
]


def _no_build():
    raise AssertionError("the firmware was built before the input was checked")


@pytest.mark.parametrize("argv,message", CASES, ids=[" ".join(a[:2]) + f" #{k}" for k, (a, _) in enumerate(CASES)])
def test_bad_input_gives_one_line_and_a_nonzero_exit(argv, message, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "JUNK").write_bytes(b"junk\n")
    (tmp_path / "TEXT.pt").write_text("hello\n")
    shutil.copy(ROOT / "firmware" / "weights" / "weights.bin", tmp_path / "BLOB")
    (tmp_path / "DIR").mkdir()
    (tmp_path / "DIR" / "cat.jpg").write_bytes(b"a photo, not a recording")
    before = sorted(tmp_path.rglob("*"))
    built = []  # bad input is refused before the firmware is built: a build only delays the answer (and can fail)
    monkeypatch.setattr("host.firmware.pio.build", lambda *a, **k: built.append(a) or _no_build())
    parsed = True
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own errors: usage, then one error line
        code, parsed = exc.code, False
    err = capsys.readouterr().err
    lines = [row for row in err.splitlines() if "error" in row]
    assert code != 0 and code is not None
    assert len(lines) == 1 and message in lines[0], err
    assert "Traceback" not in err
    assert not built, f"built the firmware {built} before refusing"
    if parsed:  # past argparse: the error is all there is (no progress bar drawn first)
        assert err.strip() == lines[0], err
    # a refused command leaves nothing behind (no empty output directory) and touches no file that was there
    assert sorted(tmp_path.rglob("*")) == before
    assert (tmp_path / "DIR" / "cat.jpg").read_bytes() == b"a photo, not a recording"


def test_a_plant_that_fails_to_start_is_one_line(tmp_path, monkeypatch, capsys):
    """A third-party plant whose constructor raises anything (its serial port is missing, say) is one line naming
    the error, for every command that makes one."""
    (tmp_path / "brokenplant.py").write_text(
        "from host.plant.springs import SpringRobot\n"
        "class NoPort(SpringRobot):\n"
        "    def __init__(self, seed=0, rate_hz=100.0):\n"
        "        open('/dev/ttyUSB-not-there')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    for argv in (["sitl", "--plant", "brokenplant:NoPort"],
                 ["collect", "--out", str(tmp_path / "r"), "--minutes", "1", "--quiet", "--plant", "brokenplant:NoPort"]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "FileNotFoundError" in err and "could not be made" in err, err
    assert not (tmp_path / "r").exists()
