"""The `host` command line: sweep and bench outputs, one-line errors for bad input, and no surprises (issue 16)."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from host.cli import main


def test_sim_sweep_writes_figure_table_and_numbers(tmp_path, capsys):
    out = tmp_path / "sweep"
    assert main(["sim", "sweep", "--out", str(out), "--speeds", "2.5,10", "--seed", "3"]) == 0
    metrics = json.loads((out / "sweep.json").read_text())
    assert set(metrics["speeds"]) == {"0.1", "2.5", "10"}
    assert (out / "sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with (out / "sweep.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert {r["speed_mm_s"] for r in rows} == {"0.1", "2.5", "10"}
    ten = [r for r in rows if r["speed_mm_s"] == "10"]
    assert max(float(r["tension1_N"]) for r in ten) > 30.0  # the pull is in the data, not just the header
    printed = capsys.readouterr().out
    assert "hysteresis" in printed and "sweep.png" in printed


def test_bench_sim_writes_the_documented_keys(tmp_path, capsys):
    path = tmp_path / "bench" / "sim.json"
    assert main(["bench", "sim", "--hours", "0.01", "--repeat", "1", "--json", str(path)]) == 0
    result = json.loads(path.read_text())
    for key in ("realtime_factor", "robot_seconds", "wall_seconds"):
        assert result[key] > 0
    assert result["robot_seconds"] == pytest.approx(36.0)
    assert result["realtime_factor"] == pytest.approx(result["robot_seconds"] / result["wall_seconds"])
    assert "real-time factor" in capsys.readouterr().out


def test_sim_params_lists_units_and_sources(capsys):
    assert main(["sim", "params"]) == 0
    line = next(row for row in capsys.readouterr().out.splitlines() if row.startswith("servo.travel"))
    assert "63.0" in line and "mm" in line and "paper" in line


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["sim", "sweep", "--out", "/proc/forbidden/x"], "cannot create output directory"),
        (["sim", "sweep", "--out", "x", "--speeds", "fast"], "speeds must be numbers"),
        (["sim", "sweep", "--out", "x", "--speeds", "-1"], "positive"),
        (["sim", "sweep", "--out", "x", "--robot-config", "/nonexistent.toml"], "does not exist"),
        (["bench", "sim", "--hours", "0"], "must be positive"),
    ],
)
def test_bad_input_is_one_line_and_nonzero(tmp_path, args, fragment):
    proc = subprocess.run([sys.executable, "-m", "host.cli", *args], capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode != 0
    assert fragment in proc.stderr
    assert "Traceback" not in proc.stderr
    assert len([row for row in proc.stderr.splitlines() if "error" in row]) == 1


ROOT = Path(__file__).resolve().parents[1]


def test_version_names_the_package_and_the_protocol(capsys):
    from host import __version__
    from host.protocol.messages import PROTOCOL_VERSION

    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0
    assert capsys.readouterr().out.strip() == f"host {__version__} (serial protocol {PROTOCOL_VERSION})"


# what `host --help`, `--version` and each serial command run before they touch a port (socket://127.0.0.1:1
# refuses at once), and the modules behind them (SITL, QEMU): none may need torch, which takes seconds to import
NO_TORCH = r"""
import sys
from host.cli import main
for argv in (["--help"], ["--version"], ["sitl", "--help"]):
    try:
        main(argv)
    except SystemExit:
        pass
port = "socket://127.0.0.1:1"
for argv in (["run", "idle", "--port", port], ["monitor", "--port", port], ["doctor", "--port", port],
             ["tare", "--port", port], ["calibrate", "gauges", "--port", port, "--loads", "0,5,10"],
             ["upload-weights", sys.argv[1], "--port", port]):
    assert main(argv) == 2, argv
import host.firmware.sitl, host.firmware.qemu, host.board.serial_plant, host.board.doctor, host.board.gauges
print(sorted(m for m in sys.modules if m.split(".")[0] in ("torch", "onnx", "onnxruntime", "matplotlib")))
"""


def test_help_version_and_the_serial_commands_do_not_import_torch():
    proc = subprocess.run([sys.executable, "-c", NO_TORCH, str(ROOT / "firmware" / "weights" / "weights.bin")],
                          capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == "[]"
    assert proc.stderr.count("cannot open port") == 6  # each command did reach the port


def test_help_shows_every_default():
    import argparse
    import re

    from host.cli import build_parser

    def parsers(p):
        yield p
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction):
                for child in action.choices.values():
                    yield from parsers(child)

    missing, helps = [], {}
    for p in parsers(build_parser()):
        helps[p.prog] = " ".join(p.format_help().split())
        formatter = p._get_formatter()
        for action in p._actions:
            meaningful = action.option_strings and action.default not in (None, [], argparse.SUPPRESS) \
                and action.default is not False
            if meaningful and not re.search(r"\bdefault\b(?!_)", formatter._expand_help(action) if action.help
                                            else ""):
                missing.append(f"{p.prog} {action.option_strings[0]}")
    assert not missing, missing
    run_line = next(line for line in build_parser().format_help().splitlines() if line.strip().startswith("run "))
    assert "collect" not in run_line  # host run refuses it
    text = helps["host train"]
    for shown in ("--seq SEQ TBPTT chunk / window length in ticks (default: 200)",
                  "(default: 120, more on a recording too short", "(default: 16, fewer on a recording too short",
                  "3e-3 with adam, 0.005 with sgd", "initial weights and of the training streams (default: 0)"):
        assert shown in text


def test_only_picks_whole_rows():
    from host.learn.compare import ROWS, row_label, selects

    def picked(word):
        return [row_label(r) for r in ROWS if selects(word, r)]

    assert picked("MLP") == ["MLP, current command only"]
    assert picked("window-mlp") == picked("history-window MLP") == ["history-window MLP (seq 200)"]
    assert picked("lstm-64") == ["LSTM-64 (seq 100)", "LSTM-64 (seq 200)"]
    assert picked("LSTM-64 (seq 200)") == ["LSTM-64 (seq 200)"]
    assert picked("LSTM") == [row_label(r) for r in ROWS if r.arch == "lstm"]
    assert picked("64") == []


def test_each_table_row_trains_into_its_own_file():
    """The play row is an LSTM-64 of seq 200 too: it overwrote the plain row's model in the work folder."""
    from host.learn.compare import ROWS, row_file

    assert len({row_file(r) for r in ROWS}) == len(ROWS)


def test_port_takes_pyserial_urls_and_device_names(tmp_path, capsys):
    from host.cli.common import UserError, _check_port

    for port in ("sitl", "loop://", "socket://localhost:4000", "rfc2217://host:2217", "COM3", r"\\.\COM10"):
        _check_port(port)
    with pytest.raises(UserError, match="--port '/dev/ttyNOPE0' does not exist"):
        _check_port("/dev/ttyNOPE0")
    # a URL reaches pyserial, whose own error names it
    assert main(["monitor", "--port", "socket://127.0.0.1:1"]) == 2
    err = capsys.readouterr().err
    assert "cannot open port 'socket://127.0.0.1:1'" in err and "does not exist" not in err


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli") / "rec"
    assert main(["collect", "--out", str(root), "--minutes", "1", "--quiet"]) == 0
    return root


TINY = ["--arch", "gru", "--hidden", "8", "--seq", "50", "--epochs", "1", "--batch", "2", "--deadband", "paper",
        "--threads", "1", "--quiet"]


def test_train_keeps_a_dotted_name_and_never_overwrites_silently(recording, tmp_path, capsys):
    model = tmp_path / "models" / "gru8-lr1.5e-3"
    assert main(["train", "--data", str(recording), "--out", str(model), *TINY]) == 0
    written = tmp_path / "models" / "gru8-lr1.5e-3.pt"
    assert f"wrote {written}" in capsys.readouterr().out
    assert sorted(p.name for p in written.parent.iterdir()) == ["gru8-lr1.5e-3.pt"]
    first = written.read_bytes()
    # again, with or without the .pt: refused, the model file untouched
    for out in (model, written):
        assert main(["train", "--data", str(recording), "--out", str(out), *TINY]) == 2
        assert "exists; give --overwrite" in capsys.readouterr().err
        assert written.read_bytes() == first
    assert main(["train", "--data", str(recording), "--out", str(written), *TINY, "--overwrite", "--seed", "1"]) == 0
    assert written.read_bytes() != first


def test_train_checks_its_output_before_the_first_epoch(recording, capsys):
    assert main(["train", "--data", str(recording), "--out", "/proc/m", *TINY[:-1]]) == 2
    err = capsys.readouterr().err
    assert err.strip() == "host: error: --out '/proc/m.pt' cannot be written: No such file or directory"


def test_export_weights_writes_outside_the_tracked_firmware_folder(tmp_path, monkeypatch, capsys):
    from host.fixedpoint.export import DEFAULT_OUT

    tracked = ROOT / "firmware" / "weights" / "weights.bin"
    before = tracked.read_bytes()
    monkeypatch.chdir(tmp_path)
    assert main(["export-weights", str(ROOT / "models" / "lstm32.pt"), "--no-eval"]) == 0
    assert (tmp_path / "out" / "weights" / "weights.bin").read_bytes()[:4] == b"TCLW"
    assert tracked.read_bytes() == before
    assert DEFAULT_OUT == ROOT / "firmware" / "weights"  # where --firmware writes, on purpose only
    assert "out/weights" in capsys.readouterr().out


def test_a_model_file_is_taken_wherever_a_weight_blob_is():
    from host.cli.common import _read_blob
    from host.fixedpoint.blob import check

    # upload-weights, experiment and bench rest read --weights through _read_blob
    assert check(_read_blob(str(ROOT / "models" / "lstm32.pt"))).hidden == 32


def test_run_prints_the_mode_by_name(program, capsys):
    assert main(["run", "hold", "--port", "sitl", "--seconds", "0.3"]) == 0
    out = capsys.readouterr().out
    assert "hold mode after 0.3 s" in out and "mode 3" not in out
