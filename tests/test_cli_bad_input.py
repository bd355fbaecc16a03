"""Every command, given a bad port, a bad file or a bad parameter, prints one clear line and exits non-zero."""

from __future__ import annotations

import pytest

from host.cli import main

CASES = [
    (["collect", "--out", "/proc/forbidden/x", "--minutes", "1"], "cannot write"),
    (["collect", "--out", "r", "--port", "/nonexistent", "--minutes", "1"], "does not exist"),
    (["collect", "--out", "r", "--minutes", "-1"], "must be positive"),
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
    (["experiment", "insertion", "--lambda", "1,2"], "lambda must be A,B,C or one value"),
    (["experiment", "insertion", "--lambda", "0"], "positive newtons"),
    (["experiment", "impulse", "--beta", "0"], "must be positive"),
    (["data", "info", "/nonexistent"], "is not a directory"),
    (["bench", "collect", "--hours", "0"], "must be positive"),
    (["bench", "train", "--data", "/nonexistent", "--reference", "nope.pt"], "is not a directory"),
    (["bench", "soak", "--rate", "7"], "must divide 20000"),
    (["bench", "firmware", "--json", "/proc/forbidden/x.json"], "cannot create output directory"),
    (["xbuild", "--json", "/proc/forbidden/x.json"], "cannot create output directory"),
    (["flash", "JUNK", "--env", "nucleo_f446re"], "is not a model file"),
]


@pytest.mark.parametrize("argv,message", CASES, ids=[" ".join(a[:2]) + f" #{k}" for k, (a, _) in enumerate(CASES)])
def test_bad_input_gives_one_line_and_a_nonzero_exit(argv, message, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "JUNK").write_bytes(b"junk\n")
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own errors: usage, then one error line
        code = exc.code
    err = capsys.readouterr().err
    lines = [row for row in err.splitlines() if "error" in row]
    assert code != 0 and code is not None
    assert len(lines) == 1 and message in lines[0], err
    assert "Traceback" not in err
