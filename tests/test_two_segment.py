"""The two-segment, six-tendon robot: its configuration, the coupling of its segments in the simulator, and its collection."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

from host.cli import main
from host.firmware.pio import build, env_for
from host.fixedpoint import blob as wb
from host.data.recording import open_recording
from host.data.surface import TensionBand
from host.sim.config import ConfigError, load_config
from host.sim.robot import SimulatedRobot


@pytest.fixture(scope="module")
def two():
    return load_config("two-segment")


def _settled(robot: SimulatedRobot, offsets: np.ndarray, seconds: float = 4.0):
    """Hold home + offsets until the robot settles; the last tick's samples and the bends of its sub-segments."""
    cmd = np.tile(robot.home_cables() + offsets, (int(seconds * robot.rate_hz), 1))
    s = robot.step(cmd)
    return s, robot.b[0].copy()


def test_the_preset_has_six_cables_in_two_segments(two):
    assert two.tendon_count == 6 and two.segments == 2
    robot = SimulatedRobot(two, seed=0)
    assert robot.segments == [[0, 1, 2], [3, 4, 5]]
    assert len(robot.home_cables()) == 6
    s, _ = _settled(robot, np.zeros(6), 2.0)
    np.testing.assert_allclose(s.tension_true[-1], two.si("tendons.home_tension"), atol=0.3)  # home pretension
    assert s.tension.shape == (200, 6) and s.adc.shape == (200, 6)
    assert abs(s.tip[-1, 2] - 400.0) < 1.0  # two 200 mm segments, standing straight


def test_per_cable_lists_follow_the_cable_count(tmp_path):
    # left out: the default's three values repeat per segment and the wiring is straight through
    path = tmp_path / "two.toml"
    path.write_text('[geometry]\nsegments = { value = 2, unit = "" }\ndisk_count = { value = 7, unit = "" }\n')
    cfg = load_config(path)
    assert cfg.si("sensor.gain_error") == (0.015, -0.02, 0.01) * 2
    assert cfg.si("wiring.gauge_channel") == (1, 2, 3, 4, 5, 6)
    # given with the wrong length: one line naming the key and the count
    path.write_text(path.read_text() + '[sensor]\noffset_error = { value = [1.0, 2.0, 3.0, 4.0], unit = "" }\n')
    with pytest.raises(ConfigError, match=r"sensor.offset_error': expected a list of 6 \(one per cable\), not 4"):
        load_config(path)
    # segments must share the sub-segments equally
    path.write_text('[geometry]\nsegments = { value = 2, unit = "" }\ndisk_count = { value = 4, unit = "" }\n')
    with pytest.raises(ConfigError, match="cannot share the 3 sub-segments"):
        load_config(path)


def test_a_distal_tendon_bends_both_segments_and_a_proximal_one_only_its_own(two):
    robot = SimulatedRobot(two, seed=0)
    pull = np.zeros(6)
    pull[3] = 2.0  # distal cable 4, along +y
    _, bend = _settled(robot, pull)
    proximal, distal = bend[:3, 1].sum(), bend[3:, 1].sum()
    assert proximal > 0.005 and distal > 0.05, bend  # both bend toward +y (b_y > 0 moves the tip to +y)
    assert robot.step(np.tile(robot.home_cables() + pull, (1, 1))).tip[-1, 1] > 5.0

    robot.reset(0)
    pull = np.zeros(6)
    pull[0] = 2.0  # proximal cable 1, the same direction
    s, bend = _settled(robot, pull)
    assert bend[:3, 1].sum() > 0.05  # the proximal segment bends toward it
    # the distal tendons run through the bent proximal segment: the one beside cable 1 is shortened and goes
    # slacker, the other two are stretched. That coupling is what the predictor must learn for six cables.
    t = s.tension_true[-1]
    assert t[3] < two.si("tendons.home_tension") - 1.0 and min(t[4], t[5]) > two.si("tendons.home_tension"), t
    # and the distal segment, held by its tendons, turns back: an S
    assert bend[3:, 1].sum() < -0.02, bend


def test_a_distal_tendon_rubs_along_both_segments(two):
    """Guide friction grows with the wrap a tendon runs through, and a distal tendon runs through the proximal
    segment's bends too: pulled the same way, distal cable 4 loses a larger share of its tension between servo and
    tip when the proximal segment is bent."""

    def loss_ratio(proximal_bend: float) -> float:
        robot = SimulatedRobot(two, seed=0)
        hold = np.zeros(6)
        hold[1], hold[2] = proximal_bend, -proximal_bend / 2  # the proximal segment bent, cable 4's own held
        hold[3] = 1.5
        _settled(robot, hold, 4.0)
        pull = np.tile(robot.home_cables() + hold, (100, 1))
        pull[:, 3] += np.linspace(0.0, 1.0, 100)  # cable 4 slides: its capstan friction is kinetic
        s = robot.step(pull)
        gauge_side, robot_side = s.tension_true[-1, 3], robot.td[0, 3]
        return (gauge_side - robot_side) / (gauge_side + robot_side)

    straight, bent = loss_ratio(0.0), loss_ratio(1.5)
    assert straight > 0.0 and bent > 1.2 * straight, (straight, bent)


def test_the_three_cable_robot_is_the_same_robot_written_out(tmp_path):
    """Naming the paper robot's segment keys explicitly changes nothing, bit for bit."""
    path = tmp_path / "one.toml"
    path.write_text('[geometry]\nsegments = { value = 1, unit = "" }\ntendons_per_segment = { value = 3, unit = "" }\n')
    a, b = SimulatedRobot(None, seed=4), SimulatedRobot(load_config(path), seed=4)
    cmd = a.home_cables() + np.cumsum(np.random.default_rng(1).normal(0, 0.05, (2000, 3)), axis=0)
    np.testing.assert_array_equal(a.step(cmd).tension, b.step(cmd).tension)


def test_contact_on_the_two_segment_robot_stays_stable(two):
    """The preset's 1 ms step with a wall pressed by the distal segment: finite, bounded contact."""
    from host.plant import Plane

    robot = SimulatedRobot(two, seed=0)
    robot.set_obstacles([Plane(point=(0.0, 25.0, 0.0), normal=(0.0, -1.0, 0.0))])
    pull = np.zeros(6)
    pull[3] = 3.0  # bend toward +y, into the wall
    s = robot.step(np.tile(robot.home_cables() + pull, (600, 1)))
    assert np.all(np.isfinite(s.tension_true)) and np.all(np.isfinite(s.tip))
    assert s.contact_force[-100:].mean() > 0.05  # it reached the wall and presses on it
    assert s.tip[:, 1].max() < 25.0 + 5.0  # and does not pass through it
    assert s.tension_external[-1].std() > 0.0


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """Four minutes of the two-segment robot through `host collect`, as the README gives it."""
    out = tmp_path_factory.mktemp("two") / "rec"
    assert main(["collect", "--out", str(out), "--minutes", "4", "--seed", "3", "--robot-config", "two-segment"]) == 0
    return out


def test_collection_covers_both_segments_inside_the_band(recording):
    rec = open_recording(recording)
    assert rec.cables == 6
    meta = rec.meta
    assert len(meta["surfaces"]) == 2 and meta["surface"] == meta["surfaces"][0]
    assert meta["plant"]["robot_config"]["geometry"]["segments"]["value"] == 2
    command = rec.cable_array("command")
    tension = rec.cable_array("tension")
    assert command.shape[1] == 6
    band = TensionBand(*meta["band"])
    inside = np.mean(np.all((tension >= band.low) & (tension <= band.high), axis=1))
    assert inside > 0.98
    # each segment bends: its own (x, y) over the run, not only the first segment's
    home = np.asarray(SimulatedRobot(load_config("two-segment"), seed=0).home_cables())
    from host.data.surface import XYC

    for seg in ((0, 1, 2), (3, 4, 5)):
        xy = (command[:, seg] - home[list(seg)]) @ XYC[:2].T
        assert np.percentile(np.hypot(xy[:, 0], xy[:, 1]), 90) > 1.0, seg
    # and the segments move independently of each other
    x1 = (command[:, :3] - home[:3]) @ XYC[0]
    x2 = (command[:, 3:] - home[3:]) @ XYC[0]
    assert abs(np.corrcoef(x1, x2)[0, 1]) < 0.8
    # the region of cable space spans six cables (13 faces: each cable, its neighbours, the common take-up)
    region = meta["region"]
    assert len(region["directions"]) == len(region["lo_nm"]) == len(region["hi_nm"]) == 13
    assert all(len(d) == 6 for d in region["directions"])
    assert all(lo < hi for lo, hi in zip(region["lo_nm"], region["hi_nm"]))
    floors = [run["noise_floor"] for run in meta["runs"] if "noise_floor" in run]
    assert floors and all(len(f["mae_N_per_cable"]) == 6 for f in floors)


def test_the_fig2_sweep_runs_per_cable(tmp_path, capsys):
    out = tmp_path / "sweep"
    assert main(["sim", "sweep", "--out", str(out), "--robot-config", "two-segment", "--cable", "all",
                 "--speeds", "2.5", "--amplitude", "3"]) == 0
    for cable in range(1, 7):
        metrics = json.loads((out / f"cable{cable}" / "sweep.json").read_text())
        assert metrics["cable"] == cable
        fast = metrics["speeds"]["2.5"]
        assert fast["rise_slope_N_per_mm"] > 1.0 and fast["hysteresis_offset_N"] > 0.0
        header = (out / f"cable{cable}" / "sweep.csv").read_text().splitlines()[0]
        assert "tension6_N" in header
    assert main(["sim", "sweep", "--out", str(tmp_path / "x"), "--cable", "4"]) != 0
    assert "the robot has 3 cables, not 4" in capsys.readouterr().err


def _s_centreline(tube, n=400):
    """Points along an S-tube's centreline, in m, walked piece by piece from its mouth (lead-in, bend, bend back,
    exit), with each point's unit tangent."""
    e = np.array([np.cos(np.radians(tube.bend_direction)), np.sin(np.radians(tube.bend_direction)), 0.0])
    z = np.array([0.0, 0.0, 1.0])
    p = np.array([0.0, 0.0, tube.entry_z]) / 1000
    points = []
    rb1, rb2 = tube.bend_radius / 1000, (tube.second_bend_radius or tube.bend_radius) / 1000
    angle = 0.0  # the tangent's angle from +z toward e
    pieces = [(tube.straight_length / 1000, 0.0), (rb1 * np.radians(tube.bend_angle), 1 / rb1),
              (rb2 * np.radians(tube.second_bend_angle), -1 / rb2), (0.05, 0.0)]
    for length, curvature in pieces:
        count = max(1, int(np.ceil(length / 2e-4)))
        step = length / count  # each piece walked to its exact end
        for _ in range(count):
            t = np.sin(angle) * e + np.cos(angle) * z
            points.append((p.copy(), t))
            p = p + step * (np.sin(angle + 0.5 * step * curvature) * e + np.cos(angle + 0.5 * step * curvature) * z)
            angle += step * curvature
    return points


def test_an_s_tube_bends_one_way_then_back():
    from host.plant import Tube
    from host.sim import kernel as K
    from host.sim.robot import _pack_obstacles

    tube = Tube(inner_radius=14.0, bend_radius=250.0, bend_angle=30.0, entry_z=410.0, straight_length=10.0,
                bend_direction=90.0, second_bend_angle=30.0, second_bend_radius=200.0)
    row = _pack_obstacles([tube])[0]
    normal = np.zeros(3)
    worst_on, worst_off = 0.0, 0.0
    for p, t in _s_centreline(tube)[::37]:
        worst_on = max(worst_on, K._tube_distance(*p, row, normal))
        side = np.cross(t, [1.0, 0.0, 0.0])  # across the bend plane and across the tube
        side /= np.linalg.norm(side)
        d = K._tube_distance(*(p + 0.005 * side), row, normal)
        worst_off = max(worst_off, abs(d - 0.005))
        assert abs(normal @ side - 1.0) < 1e-3  # the outward normal points from the centreline to the point
    assert worst_on < 2e-5 and worst_off < 2e-5, (worst_on, worst_off)
    # the exit runs parallel to the lead-in again: the S turned back by what it turned
    exit_point, exit_tangent = _s_centreline(tube)[-1]
    np.testing.assert_allclose(exit_tangent, [0.0, 0.0, 1.0], atol=1e-6)
    assert exit_point[1] > 0.05  # and offset sideways, toward +y (bend_direction 90 deg)
    # with no second bend the tube is the paper's: the packed row and the distances are as before
    single = Tube(inner_radius=13.0, bend_radius=63.0, bend_angle=90.0, entry_z=110.0, straight_length=10.0)
    assert _pack_obstacles([single])[0][8] == 0.0


def test_the_readme_path_trains_and_evaluates_a_six_cable_model(recording, tmp_path, capsys):
    model = tmp_path / "two"
    assert main(["train", "--data", str(recording), "--out", str(model), "--epochs", "3", "--threads", "1"]) == 0
    numbers = tmp_path / "suite.json"
    assert main(["evaluate", f"{model}.pt", "--suite", "--robot-config", "two-segment", "--seeds", "1",
                 "--json", str(numbers)]) == 0
    suite = json.loads(numbers.read_text())
    scenarios = suite["scenarios"]
    assert len(scenarios["steps"]["runs"]) == 6 and len(scenarios["two cables"]["runs"]) == 6  # every cable
    assert all(len(row["mae_N_per_cable"]["median"]) == 6 for row in scenarios.values())
    assert len(suite["rest_error"]["per_cable"]) == 6 and suite["robot"]["matches_model"]
    for row in scenarios.values():  # a model that learned something: far below the tension's own spread
        assert 0.0 < row["mae_N"]["median"] < 6.0
    # the six-cable firmware build runs it: export writes a six-cable blob (four minutes hold too short a validation
    # block to score the integer model on, hence --no-eval), which that build takes and the three-cable one refuses
    capsys.readouterr()
    assert main(["export-weights", f"{model}.pt", "--out", str(tmp_path / "w"), "--data", str(recording),
                 "--no-eval"]) == 0
    blob = tmp_path / "w" / "weights.bin"
    assert wb.check(blob.read_bytes()).cables == 6
    six = subprocess.run([str(build(env_for("native", 6))), "check", str(blob)], capture_output=True, text=True)
    assert six.returncode == 0 and "cables 6" in six.stdout
    three = subprocess.run([str(build("native")), "check", str(blob)], capture_output=True, text=True)
    assert three.returncode != 0 and "this build 3" in three.stderr
