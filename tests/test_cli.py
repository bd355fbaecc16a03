"""The `host` command line: sweep and bench outputs, and one-line errors for bad input."""

import csv
import json
import subprocess
import sys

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
