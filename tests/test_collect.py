"""`host collect` on the simulator: the band holds, segments show their drawn styles, coverage leaves the paper's
surface with rests and power cycles, and recordings survive SIGKILL."""

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from host.cli import main
from host.cli.common import simulator_factory
from host.data.collect import collect
from host.data.summary import summarize
from host.data.recording import open_recording
from host.sim import SimulatedRobot, load_config
from host.data.region import violations_mm
from host.data.surface import TensionBand, TensionSurface, cables_to_xyc

BAND = TensionBand(5.0, 40.0)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    root = tmp_path_factory.mktemp("collect") / "rec"
    result = collect(root, simulator_factory(load_config()), 15 * 60.0, BAND, seed=4, progress=False,
                     part_seconds=300.0, recipe="paper")
    return root, result


@pytest.fixture(scope="module")
def coverage(tmp_path_factory):
    root = tmp_path_factory.mktemp("coverage") / "rec"
    result = collect(root, simulator_factory(load_config()), 30 * 60.0, BAND, seed=5, progress=False)
    return root, result


def _off_surface_mm(rec) -> np.ndarray:
    """How far each commanded pose's common take-up lies from the explored surface c = f(x, y), mm."""
    surface = TensionSurface.from_dict(rec.meta["surface"])
    home = SimulatedRobot(load_config()).home_cables()
    xyc = cables_to_xyc(rec.cable_array("command") - home)
    return xyc[:, 2] - surface.c_at(xyc[:, :2])


def test_the_paper_recipe_stays_on_its_surface_and_coverage_leaves_it(recording, coverage):
    paper = np.abs(_off_surface_mm(open_recording(recording[0])))
    cov = np.abs(_off_surface_mm(open_recording(coverage[0])))
    assert np.quantile(paper, 0.99) < 0.6  # only the band's back-off moves the paper's commands off the sheet
    assert np.quantile(cov, 0.5) > 0.5 and np.quantile(cov, 0.95) > 2.0
    assert summarize(coverage[0])["inside_band_fraction"] >= 0.99


def test_coverage_rests_power_cycles_and_single_cable_moves(coverage):
    root, _ = coverage
    rec = open_recording(root)
    cols = rec.columns("t", "run")
    command = rec.cable_array("command")
    kinds = [s["kind"] for s in rec.segments]
    assert kinds[0] == "power_on" and {"surface", "excursion", "rest", "power_on"} <= set(kinds)
    assert np.all(np.diff(cols["t"]) > 0) and np.allclose(np.diff(cols["t"]), 0.01)
    runs = np.unique(cols["run"])
    assert len(runs) >= 4 and len(rec.meta["runs"]) == len(runs)
    home = command[0]
    for r in runs:  # every run is a power-on: it starts at home, standing still, with the robot just switched on
        first = np.flatnonzero(cols["run"] == r)[:300]
        np.testing.assert_allclose(command[first], np.tile(home, (len(first), 1)), atol=1e-9)
    assert all(r.get("power_cycle") for r in rec.meta["runs"][1:])
    step = np.abs(np.diff(command, axis=0))
    moving = step > 1e-4
    single = moving.sum(axis=1) == 1  # one cable moving alone, as the deadband law moves them
    assert single.mean() > 0.005
    still = ~moving.any(axis=1)
    run_lengths = np.diff(np.flatnonzero(np.concatenate([[True], still[1:] != still[:-1], [True]])))
    assert run_lengths.max() >= 10 * 100  # at least one rest of 10 s


def test_the_recording_carries_its_region(coverage):
    rec = open_recording(coverage[0])
    region = rec.meta["region"]
    command = rec.cable_array("command")
    outside = np.any(violations_mm(region, command) > 0, axis=1)
    assert 0 < outside.mean() < 0.01  # the bounds leave out only stray samples on each face
    assert not np.any(violations_mm(region, command[:1]) > 0)  # home, where every run starts, is inside


def test_the_learned_surface_keeps_the_band(recording):
    root, result = recording
    summary = summarize(root)
    assert summary["rows"] == 90_000 and summary["duration_s"] == pytest.approx(900.0)
    assert summary["inside_band_fraction"] >= 0.99
    tension = open_recording(root).cable_array("tension")
    assert tension.min() > 0.0 and tension.max() < 65.0
    assert result.explored_points > 20
    assert summary["parts"] == 3 and summary["damage"] == []


def test_segments_show_their_drawn_motion_styles(recording):
    root, _ = recording
    rec = open_recording(root)
    cols = rec.columns("x", "y", "segment", "sleeping")
    segments = rec.segments
    assert len(segments) == 45  # a new style every 20 s
    assert len({(s["velocity"], s["jerkiness"]) for s in segments}) == 45
    pause_rates, drawn = [], []
    for seg in segments:
        sel = np.flatnonzero(cols["segment"] == seg["segment"])
        xy = np.column_stack([cols["x"][sel], cols["y"][sel]])
        sleeping = cols["sleeping"][sel]
        step = np.diff(xy, axis=0)
        moving = ~sleeping[1:] & ~sleeping[:-1]
        speed = np.linalg.norm(step[moving], axis=1) * 100.0
        assert np.median(speed) == pytest.approx(seg["velocity"], rel=0.01)
        both = moving[1:] & moving[:-1]
        heading = np.arctan2(step[:, 1], step[:, 0])
        turn = np.abs(np.angle(np.exp(1j * np.diff(heading))))[both] * 100.0
        assert np.quantile(turn, 0.99) <= seg["jerkiness"] * 1.01
        pauses = np.sum(np.diff(sleeping.astype(int)) == 1)
        pause_rates.append(pauses / max(1e-9, np.sum(~sleeping) / 100.0))
        drawn.append(seg["sleepiness"])
    assert np.corrcoef(drawn, pause_rates)[0, 1] > 0.7


def test_metadata_and_ground_truth(recording):
    root, _ = recording
    rec = open_recording(root)
    meta = rec.meta
    for key in ("software_version", "seed", "rate_hz", "band", "surface", "plant", "runs"):
        assert key in meta
    assert meta["plant"]["robot_config"]["geometry"]["disk_spacing"]["value"] == 33.0
    assert meta["plant"]["calibration"]["gain_counts_per_newton"] == [50.0] * 3
    true = rec.cable_array("tension_true")
    np.testing.assert_array_equal(rec.cable_array("tension_internal"), true)  # unloaded: all internal
    assert np.all(rec.cable_array("tension_external") == 0.0)
    measured = rec.cable_array("tension")
    # the gauge reads the true tension, give or take calibration error and the filter's 12.8 ms lag
    assert np.median(np.abs(measured - true)) < 0.6
    assert min(np.corrcoef(measured[:, i], true[:, i])[0, 1] for i in range(3)) > 0.99


def test_resume_continues_as_a_new_run(tmp_path):
    root = tmp_path / "rec"
    factory = simulator_factory(load_config())
    collect(root, factory, 120.0, BAND, seed=1, progress=False, recipe="paper")
    collect(root, factory, 240.0, BAND, seed=1, resume=True, progress=False, recipe="coverage")  # keeps "paper"
    rec = open_recording(root)
    t = rec.columns("t", "run")
    assert len(t["t"]) == 24_000
    assert np.all(np.diff(t["t"]) > 0) and np.allclose(np.diff(t["t"]), 0.01)
    assert set(t["run"]) == {0, 1} and len(rec.meta["runs"]) == 2
    assert [s["segment"] for s in rec.segments] == list(range(12))
    assert any(e["kind"] == "resume" for e in rec.events)
    with pytest.raises(Exception, match="same band"):
        collect(root, factory, 300.0, TensionBand(6.0, 40.0), resume=True, progress=False)


def test_sigkill_mid_recording_then_resume(tmp_path):
    root = tmp_path / "rec"
    cmd = [sys.executable, "-m", "host.cli", "collect", "--out", str(root), "--minutes", "40", "--part-seconds", "60",
           "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while len(list(root.glob("part-*.parquet"))) < 3 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, "the collector finished before it could be killed"
    info = subprocess.run([sys.executable, "-m", "host.cli", "data", "info", str(root), "--json"],
                          capture_output=True, text=True)
    assert info.returncode == 0
    before = json.loads(info.stdout)
    assert before["rows"] >= 3 * 6000 and before["duration_s"] < 2400
    resumed = subprocess.run(cmd + ["--resume"], capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr
    after = summarize(root)
    assert after["rows"] == pytest.approx(240_000, abs=2)
    runs = open_recording(root).columns("run")["run"]
    assert after["runs"] == len(np.unique(runs)) >= 2 and after["damage"] == []
    assert any(e["kind"] == "resume" for e in open_recording(root).events)
    assert after["inside_band_fraction"] >= 0.99


@pytest.mark.parametrize("args, fragment", [
    (["--port", "/dev/ttyNOPE0"], "does not exist"),
    (["--band", "30,20"], "below its high end"),
    (["--band", "5,90"], "safe force"),
    (["--band", "five,ten"], "LOW,HIGH"),
])
def test_bad_collect_input_is_one_clear_line(tmp_path, capsys, args, fragment):
    try:
        rc = main(["collect", "--out", str(tmp_path / "rec"), "--minutes", "1", "--quiet", *args])
    except SystemExit as exc:  # argparse rejects malformed values itself
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == 2 and fragment in err and "Traceback" not in err


def test_existing_recording_needs_resume_or_overwrite(tmp_path, capsys):
    root = tmp_path / "rec"
    assert main(["collect", "--out", str(root), "--minutes", "0.5", "--quiet"]) == 0
    capsys.readouterr()
    assert main(["collect", "--out", str(root), "--minutes", "0.5", "--quiet"]) == 2
    assert "--resume" in capsys.readouterr().err
    assert main(["collect", "--out", str(root), "--minutes", "0.5", "--quiet", "--overwrite"]) == 0


def test_unwritable_output(capsys):
    assert main(["collect", "--out", "/proc/forbidden/rec", "--minutes", "1", "--quiet"]) == 2
    assert "cannot write" in capsys.readouterr().err


def test_data_info_on_a_non_recording(tmp_path, capsys):
    assert main(["data", "info", str(tmp_path)]) == 2
    assert "not a recording" in capsys.readouterr().err
