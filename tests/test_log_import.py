"""`host data import` (issue 24): another lab's CSV logs, 1 to 12 actuators, become recordings that train and
evaluate like collected ones; units through pint, anti-aliased resampling, validation on whole trials or files,
and one line for every bad mapping."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from host.cli import main
from host.data.log_import import LogImportError, read_mapping, resample
from host.data.recording import open_recording
from host.learn.train import load_dataset, load_model

G = 9.80665


@pytest.fixture(scope="module")
def sources(tmp_path_factory):
    """Two short collections of the default robot (different seeds): the logs other labs' files stand in for."""
    from conftest import collected

    return [open_recording(collected(tmp_path_factory, f"src{seed}", 150.0, seed=seed)) for seed in (1, 2)]


def _write(path: Path, header: list[str], rows) -> Path:
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(header)
        writer.writerows(rows)
    return path


def _one_actuator_log(rec, path: Path) -> Path:
    """Cable 1 alone, as a lab would log a single tendon: milliseconds, motor degrees on a 10 mm wheel, kgf."""
    t = rec.columns("t")["t"]
    run = rec.columns("run")["run"]
    cmd, ten = rec.cable_array("command")[:, 0], rec.cable_array("tension")[:, 0]
    return _write(path, ["time_ms", "trial", "m1_deg", "load1_kgf"],
                  zip(t * 1000.0, run, np.degrees(cmd / 10.0), ten / G))


ONE_MAPPING = '''robot = "lab-x one tendon"
[time]
column = "time_ms"
unit = "ms"
[trial]
column = "trial"
[[actuators]]
command = { column = "m1_deg", unit = "deg", radius = "10 mm" }
tension = { column = "load1_kgf", unit = "kgf" }
'''


def test_a_one_actuator_log_is_one_cable_in_its_own_units_and_trains_and_evaluates(sources, tmp_path, capsys):
    log = _one_actuator_log(sources[0], tmp_path / "one.csv")
    mapping = tmp_path / "one.toml"
    mapping.write_text(ONE_MAPPING)
    out = tmp_path / "rec"
    assert main(["data", "import", str(log), "--mapping", str(mapping), "--out", str(out)]) == 0
    rec = open_recording(out)
    assert rec.cables == 1 and "command_2" not in rec.table().column_names  # not faked as three channels
    assert rec.meta["plant"] == {"plant": "imported", "identity": {"imported": "lab-x one tendon"}}
    assert rec.meta["rate_hz"] == 100.0 and "band" not in rec.meta and "surface" not in rec.meta
    source = sources[0]
    np.testing.assert_allclose(rec.cable_array("command")[:, 0], source.cable_array("command")[:, 0], atol=2e-5)
    np.testing.assert_allclose(rec.cable_array("tension")[:, 0], source.cable_array("tension")[:, 0], atol=2e-5)
    assert main(["data", "info", str(out)]) == 0
    assert "cables      1, imported from" in capsys.readouterr().out
    model = tmp_path / "m"
    assert main(["train", "--data", str(out), "--out", str(model), "--epochs", "2", "--threads", "1", "--quiet"]) == 0
    _, file = load_model(tmp_path / "m.pt")
    assert len(file["norm"]["command_mean"]) == 1 and len(file["deadband_N"]) == 1
    assert file["robot"] == {"imported": "lab-x one tendon"}
    assert main(["evaluate", str(tmp_path / "m.pt"), str(out), "--json", str(tmp_path / "e.json")]) == 0
    scored = json.loads((tmp_path / "e.json").read_text())["recordings"][0]
    assert np.isfinite(scored["mae_N"]) and len(scored["mae_N_per_cable"]) == 1
    capsys.readouterr()
    # a firmware build takes one cable too (-DTC_CABLES=1): export accepts the count and refuses only this short
    # log, whose training block is too short to calibrate the integer model on, in one line, nothing written
    assert main(["export-weights", str(tmp_path / "m.pt"), "--out", str(tmp_path / "w"), "--no-eval"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "training block" in err[0] and "cables" not in err[0] and not (tmp_path / "w").exists()
    # and a model of the imported robot is kept off the simulator's recordings (the one rule); the cable count
    # is checked whatever --other-robot says
    assert main(["evaluate", "models/lstm64.pt", str(out)]) == 2
    assert "another robot" in capsys.readouterr().err
    assert main(["evaluate", "models/lstm64.pt", str(out), "--other-robot"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == "host: error: the model drives 3 cable(s) and the recording has 1", err
    # the other tools take one cable too, and a collection will not continue what it did not make
    assert main(["export-onnx", str(tmp_path / "m.pt"), "--out", str(tmp_path / "m.onnx"), "--data", str(out)]) == 0
    assert main(["data", "export", str(out), "--csv", str(tmp_path / "x.csv")]) == 0
    assert "command_1" in (tmp_path / "x.csv").read_text().splitlines()[0]
    capsys.readouterr()
    assert main(["collect", "--out", str(out), "--resume", "--minutes", "1", "--quiet"]) == 2
    assert "was not made by the collector" in capsys.readouterr().err


def test_six_actuators_in_two_files_validate_on_the_last_file(sources, tmp_path):
    a, b = sources
    rows = min(a.table().num_rows, b.table().num_rows)
    t = a.columns("t")["t"][:rows]
    cmd = np.column_stack([a.cable_array("command")[:rows], b.cable_array("command")[:rows]])
    ten = np.column_stack([a.cable_array("tension")[:rows], b.cable_array("tension")[:rows]])
    cut = int(0.75 * rows)
    header = ["t"] + [f"q{i}" for i in range(1, 7)] + [f"f{i}" for i in range(1, 7)]
    files = [_write(tmp_path / f"part{k}.csv", header, (np.r_[t[i], cmd[i], ten[i]] for i in idx))
             for k, idx in enumerate((range(cut), range(cut, rows)))]
    actuators = "".join(f'[[actuators]]\ncommand = {{ column = "q{i}", unit = "mm" }}\n'
                        f'tension = {{ column = "f{i}", unit = "N" }}\n' for i in range(1, 7))
    mapping = tmp_path / "six.toml"
    mapping.write_text(f'robot = "two segments"\n[time]\ncolumn = "t"\nunit = "s"\n[validation]\nby = "files"\n'
                       f'fraction = 0.2\n{actuators}')
    out = tmp_path / "rec6"
    assert main(["data", "import", *map(str, files), "--mapping", str(mapping), "--out", str(out)]) == 0
    data = load_dataset(out)
    assert data.commands.shape[1] == 6 and data.tension.shape[1] == 6
    held = open_recording(out).meta["validation_runs"]
    assert held == [1]  # the second file, whole
    validation_rows = sum(b - a for a, b in data.validation)
    assert validation_rows == rows - cut and all(a >= cut for a, _ in data.validation)
    assert len(data.region["directions"]) == 13 and len(data.region["directions"][0]) == 6
    assert main(["train", "--data", str(out), "--out", str(tmp_path / "m6"), "--epochs", "2", "--threads", "1",
                 "--quiet"]) == 0
    _, file = load_model(tmp_path / "m6.pt")
    assert len(file["validation"]["streaming"]["mae_N_per_cable"]) == 6
    assert main(["evaluate", str(tmp_path / "m6.pt"), str(out)]) == 0


def test_a_faster_log_is_low_passed_before_it_is_resampled():
    """1 kHz samples of a 5 Hz wave plus 330 Hz, which plain decimation to 100 Hz would fold onto 30 Hz."""
    t = np.arange(0, 10, 1e-3)
    slow, fast = np.sin(2 * math.pi * 5 * t), 0.5 * np.sin(2 * math.pi * 330 * t)
    grid, values = resample(t, (slow + fast)[:, None], 100.0)
    assert np.allclose(np.diff(grid), 0.01)
    inner = slice(50, -50)  # away from the ends, where any filter has to guess
    want = np.sin(2 * math.pi * 5 * grid)
    assert np.max(np.abs(values[inner, 0] - want[inner])) < 0.02
    naive = np.interp(grid, t, slow + fast)  # what resampling without the filter gives
    assert np.max(np.abs(naive[inner] - want[inner])) > 0.3


@pytest.mark.parametrize("edit, says", [
    (lambda m: m.replace('robot = "lab-x one tendon"\n', ""), "needs robot"),
    (lambda m: m.replace('unit = "kgf"', 'unit = "blorps"'), "unknown unit 'blorps'"),
    (lambda m: m.replace('unit = "kgf"', 'unit = "mm"'), "is not a force, or a torque with a radius"),
    (lambda m: m.replace(', radius = "10 mm"', ""), "needs radius"),
    (lambda m: m.replace('column = "load1_kgf"', 'column = "load9"'), "no column 'load9'"),
    (lambda m: "colour = 3\n" + m, "unknown key(s) colour"),
    (lambda m: m + "colour = 3\n", "actuators]] 1 needs exactly command"),
    (lambda m: m + '[validation]\nby = "weekdays"\n', "by must be one of rows, trials, files"),
    (lambda m: "robot = [", "is not TOML"),
    (lambda m: m + '[validation]\nfraction = 0.3\n', "fraction applies to by"),
    (lambda m: 'validation = "files"\n' + m, "[validation] is a table"),
    (lambda m: m.replace('unit = "deg"', 'unit = "percent"'), "is not a length, or an angle with a radius"),
    (lambda m: m.replace('column = "trial"', 'column = "trial"\nkind = "x"'), "[trial] takes column"),
])
def test_a_bad_mapping_is_one_line_and_writes_nothing(edit, says, sources, tmp_path, capsys):
    log = _one_actuator_log(sources[0], tmp_path / "one.csv")
    mapping = tmp_path / "bad.toml"
    mapping.write_text(edit(ONE_MAPPING))
    out = tmp_path / "rec"
    assert main(["data", "import", str(log), "--mapping", str(mapping), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0], err
    assert not out.exists()


def test_a_log_with_a_value_that_is_no_number_names_its_line(tmp_path):
    log = _write(tmp_path / "x.csv", ["time_ms", "trial", "m1_deg", "load1_kgf"],
                 [[0, 0, 1, 1], [10, 0, 1, 1], [20, 0, "n/a", 1]])
    mapping = tmp_path / "m.toml"
    mapping.write_text(ONE_MAPPING)
    with pytest.raises(LogImportError, match="line 4: column 'm1_deg' holds 'n/a'"):
        from host.data.log_import import import_logs

        import_logs([log], mapping, tmp_path / "rec")
    assert not (tmp_path / "rec").exists()
    assert read_mapping(mapping).commands[0].scale == pytest.approx(10 * math.pi / 180)


def test_a_spreadsheets_byte_order_mark_and_a_too_short_last_trial_are_taken_in_stride(tmp_path):
    from host.data.log_import import import_logs

    # 1 kHz; trial 1 is 4 rows, 3 ms: not one tick at the 100 Hz asked for
    rows = [[k, 0 if k < 3000 else 1, 800.0 + k % 50, 1.5] for k in range(3004)]
    log = tmp_path / "bom.csv"
    with log.open("w", newline="", encoding="utf-8-sig") as fh:
        writer = csv.writer(fh)
        writer.writerow(["time_ms", "trial", "m1_deg", "load1_kgf"])
        writer.writerows(rows)
    mapping = tmp_path / "m.toml"
    mapping.write_text("rate_hz = 100\n" + ONE_MAPPING)
    meta = import_logs([log], mapping, tmp_path / "rec")
    assert meta["imported"]["runs"] == 1  # the short trial is skipped, not an error
    assert open_recording(tmp_path / "rec").table().num_rows == 300  # 2.999 s of trial 0 at 100 Hz


# --------------------------------------------------------------------------- MCAP logs
def _joint_mapping(cables: int, extra: str = "") -> str:
    """Our own MCAP export read back as another lab's log: commands from /cables/command, tensions from
    /cables/state, in the SI units ROS uses."""
    actuators = "".join(f'[[actuators]]\ncommand = {{ column = "/cables/command:position[{i}]", unit = "m" }}\n'
                        f'tension = {{ column = "/cables/state:effort[{i}]", unit = "N" }}\n' for i in range(cables))
    return f'robot = "round trip"\n[time]\ncolumn = "log_time"\nunit = "ns"\n{extra}{actuators}'


def test_an_mcap_log_in_ros2_messages_imports_as_the_recording_it_came_from(sources, tmp_path):
    rec = sources[0]
    mcap = tmp_path / "log.mcap"
    assert main(["data", "export", str(rec.root), "--mcap", str(mcap)]) == 0
    mapping = tmp_path / "mcap.toml"
    mapping.write_text(_joint_mapping(3))
    out = tmp_path / "back"
    assert main(["data", "import", str(mcap), "--mapping", str(mapping), "--out", str(out)]) == 0
    back = open_recording(out)
    assert back.meta["plant"]["plant"] == "imported" and back.meta["rate_hz"] == rec.meta["rate_hz"]
    # one run per file: the recording's first run is what the file starts with, tick for tick
    n = back.table().num_rows
    first = rec.columns("run")["run"] == 0
    ours, theirs = rec.cable_array("command")[first], back.cable_array("command")
    assert n >= 0.95 * first.sum() or n >= 0.95 * len(first)
    np.testing.assert_allclose(theirs[: min(n, len(ours))], ours[: min(n, len(ours))], atol=1e-4)
    np.testing.assert_allclose(back.cable_array("tension")[:1000], rec.cable_array("tension")[:1000], atol=1e-4)


def test_a_json_mcap_of_six_actuators_at_another_rate_trains(tmp_path):
    """Another lab's log: JSON messages on two topics at their own rates (commands at 200 Hz, load cells at 1 kHz in
    kgf), resampled to 100 Hz, anti-aliased per topic."""
    from mcap.writer import Writer

    path = tmp_path / "lab.mcap"
    rng = np.random.default_rng(0)
    with path.open("wb") as fh:
        w = Writer(fh)
        w.start()
        schema = w.register_schema("any", "jsonschema", b"{}")
        cmd = w.register_channel("/motors/target", "json", schema)
        load = w.register_channel("/loadcells", "json", schema)
        phase = rng.uniform(0, 2 * np.pi, 6)
        for k in range(200 * 60):
            t = k / 200
            q = (15 + 3 * np.sin(0.5 * t + phase)).tolist()
            w.add_message(cmd, log_time=int(t * 1e9), data=json.dumps({"pos_mm": q}).encode(), publish_time=0)
        for k in range(1000 * 60):
            t = k / 1000
            f = (1.0 + 0.2 * np.sin(0.5 * t + phase) + 0.01 * rng.normal(size=6)).tolist()
            w.add_message(load, log_time=int(t * 1e9), data=json.dumps({"cells": {"kgf": f}}).encode(),
                          publish_time=0)
        w.finish()
    actuators = "".join(f'[[actuators]]\ncommand = {{ column = "/motors/target:pos_mm[{i}]", unit = "mm" }}\n'
                        f'tension = {{ column = "/loadcells:cells.kgf[{i}]", unit = "kgf" }}\n' for i in range(6))
    mapping = tmp_path / "lab.toml"
    mapping.write_text(f'robot = "lab-y two segments"\nrate_hz = 100\n[time]\ncolumn = "log_time"\nunit = "ns"\n'
                       f'{actuators}')
    out = tmp_path / "rec"
    assert main(["data", "import", str(path), "--mapping", str(mapping), "--out", str(out)]) == 0
    rec = open_recording(out)
    assert rec.cables == 6 and rec.meta["rate_hz"] == 100
    tension = rec.cable_array("tension")
    np.testing.assert_allclose(tension.mean(0), G * 1.0, rtol=0.02)  # kgf to N
    assert tension.std(0).max() < 0.16 * G  # the 1 kHz noise filtered out: the sine (0.14 G rms) is what is left
    # its commands never stop, so no rest sizes a deadband: the paper's fixed one
    assert main(["train", "--data", str(out), "--out", str(tmp_path / "m"), "--epochs", "2", "--threads", "1",
                 "--quiet", "--deadband", "paper"]) == 0


@pytest.mark.parametrize("edit, says", [
    (lambda m: m.replace('"/cables/command:position[0]"', '"/nowhere:position[0]"'),
     "no messages on topic '/nowhere' (the file has: /cables/command"),
    (lambda m: m.replace('"/cables/command:position[0]"', '"/cables/command:speed[0]"'),
     "the messages have no field 'speed[0]'"),
    (lambda m: m.replace('"/cables/command:position[0]"', '"/cables/command"'), "an MCAP column is TOPIC:FIELD"),
    (lambda m: m.replace('"/cables/command:position[0]"', '"/cables/command:position[9]"'),
     "no field 'position[9]'"),
    (lambda m: m.replace('column = "log_time"', 'column = "stamp"'), 'give [time] column = "log_time"'),
    (lambda m: m.replace("[[actuators]]", '[trial]\ncolumn = "run"\n[[actuators]]', 1), "an MCAP file is one run"),
])
def test_a_bad_mcap_mapping_is_one_line_and_writes_nothing(edit, says, sources, tmp_path, capsys):
    mcap = tmp_path / "log.mcap"
    assert main(["data", "export", str(sources[0].root), "--mcap", str(mcap)]) == 0
    mapping = tmp_path / "bad.toml"
    mapping.write_text(edit(_joint_mapping(3)))
    capsys.readouterr()
    assert main(["data", "import", str(mcap), "--mapping", str(mapping), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0], err
    assert not (tmp_path / "out").exists()


def test_a_file_named_mcap_that_is_not_one_is_one_line(tmp_path, capsys):
    bogus = tmp_path / "notes.mcap"
    bogus.write_text("t,q\n0,1\n")
    mapping = tmp_path / "m.toml"
    mapping.write_text(_joint_mapping(1))
    assert main(["data", "import", str(bogus), "--mapping", str(mapping), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not an MCAP file" in err[0], err
