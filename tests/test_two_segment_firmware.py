"""The two-segment, six-cable robot through its own firmware builds: the QEMU image bit-identical to the native
one in closed loop, the emulated Cortex-M4 pipeline (its second group of inputs) against the specification, and
the experiments a single segment cannot do: the S-tube insertion, pushes on each segment, the rest."""

from __future__ import annotations

import numpy as np
import pytest

from host.experiments import paper as E
from host.experiments.rest import RestCase, run_case
from host.firmware.pio import build, compiled_weights_dir, env_for
from host.firmware.sitl import Sitl, Trace
from host.plant import Bar, Tube
from host.protocol.commands import params_message, set_mode
from host.protocol.link import Link
from host.sim import SimulatedRobot, load_config
from host.sim.config import load_tube_config

ROBOT = "two-segment"


@pytest.fixture(scope="module")
def program6():
    return build(env_for("native", 6))


@pytest.fixture(scope="module")
def config():
    return load_config(ROBOT)


class Pushes(Trace):
    """Presses on the tip now and then, so the compliant controller has work to do."""

    def inputs(self, tick):
        if 150 <= tick % 300 < 230:
            return None, np.array([0.0, 0.6, 0.0])
        return None, None


def _closed_loop(qemu: bool, config, ticks: int):
    trace = Pushes()
    with Sitl(rate_hz=100, seed=11, config=config, scenario=trace, paced=True, qemu=qemu) as sitl:
        assert sitl.cables == 6
        with Link(sitl.port) as link:
            sitl.attach(link)
            hello = link.handshake()
            link.request(params_message(100, sitl.robot.home_cables()))
            set_mode(link, "compliant")
            sitl.advance(ticks)
            frames = link.telemetry_through(sitl.tick)
    commands = np.array([r[5] for r in trace.rows])
    telemetry = [(t.tick, t.mode, t.faults, tuple(t.command_nm), tuple(t.tension_mN), tuple(t.f_ext_mN))
                 for t in frames]
    return hello, commands, telemetry


def test_the_six_cable_qemu_image_is_bit_identical_to_the_native_build(config):
    native = _closed_loop(False, config, 700)
    emulated = _closed_loop(True, config, 700)
    assert native[0].cables == emulated[0].cables == 6 and native[0].hidden == 64
    assert native[0].model_id == emulated[0].model_id  # the two-segment model compiled into both
    assert np.ptp(native[1], axis=0).max() > 0.2  # the controller moved the cables (mm)
    assert np.array_equal(native[1], emulated[1])
    assert len(native[2]) > 300 and native[2] == emulated[2]
    assert all(len(row[3]) == 6 for row in native[2])


def test_the_emulated_six_cable_pipeline_matches_the_specification():
    from host.firmware.budget import count_model
    from host.firmware.cortex_m import CortexM4
    from host.firmware.xbuild import build as xbuild

    elf = xbuild(env_for("qemu_netduinoplus2", 6)).elf
    blob = (compiled_weights_dir(6) / "weights.bin").read_bytes()
    counts = count_model(CortexM4(elf), blob, ticks=4, seed=6)  # raises when a command differs from the spec
    assert counts["cables"] == 6 and counts["model_step_and_control"] > 10 * counts["control_only"]


def test_contact_on_the_light_lumped_disks_is_stable():
    """The two-segment robot's 2 g lumped disks at its 1 ms step would make the contact penalty unstable; with an
    obstacle the simulator takes shorter steps, so pushing it through the S-tube stays bounded."""
    assert SimulatedRobot(load_config()).contact_substeps == 1
    robot = SimulatedRobot(load_config(ROBOT))
    tube = Tube.from_config(load_tube_config("two-segment-s-tube"))
    robot.set_obstacles([tube])
    assert robot.contact_substeps > 1
    out = robot.step(np.tile(robot.home_cables(), (2500, 1)), stage=np.minimum(np.arange(2500) * 0.29, 300.0))
    assert np.all(np.isfinite(out.contact_force)) and 1.0 < out.contact_force.max() < 30.0
    end, tangent = tube.end()
    assert np.any((out.tip - end) @ tangent > 0)  # the stage carried the tip through the whole S


def test_a_bar_pushes_one_disk_of_a_straight_robot():
    robot = SimulatedRobot(load_config(ROBOT))
    home = np.tile(robot.home_cables(), (200, 1))
    robot.step(home)
    origins, _ = robot.backbone()
    mid = origins[3] * 1000.0  # the proximal segment's last disk (three sub-segments a segment)
    robot.set_obstacles([Bar(tuple(mid + [12.0 + 3.0 - 4.0, 0.0, 0.0]), (0.0, 1.0, 0.0), 3.0)])  # 4 mm in
    out = robot.step(home)
    assert out.contact_force[-1] > 0.05
    after, _ = robot.backbone()
    moved = np.linalg.norm(after - origins, axis=1) * 1000.0
    assert after[3, 0] * 1000.0 < mid[0] - 1.0  # pushed away from the bar, toward -x
    assert moved[3] > moved[1]  # the pushed disk moved most below it


def test_the_s_tube_insertion_through_the_firmware(program6, config):
    r = E.insertion(rate_hz=100, program=program6, seed=0, cycles=1, config=config,
                    tube=Tube.from_config(load_tube_config("two-segment-s-tube")))
    on, off = r["runs"]["compliant"], r["runs"]["controller off"]
    assert on["insertions_through_tube"] == off["insertions_through_tube"] == 1
    assert on["depth_mm"] > 250  # through the lead-in, both bends and past
    assert off["seconds_above_N"]["6"] > 1.0
    assert on["seconds_above_N"]["6"] < 0.5 * off["seconds_above_N"]["6"]


def test_pushes_on_each_segment_are_answered_by_that_segments_cables(program6, config):
    r = E.impulse(rate_hz=100, program=program6, seed=0, impulses=2, config=config, depth_range_mm=(6.0, 10.0))
    inner = r["runs"]["compliant, segment 1's end"]["answers_by_segment"]
    held = r["runs"]["controller off, segment 1's end"]["answers_by_segment"]
    assert held["largest_move_mm"] == [0.0, 0.0]  # controller off: the cables hold
    assert inner["largest_move_mm"][0] > 0.3 and inner["largest_move_mm"][0] > 3 * inner["largest_move_mm"][1]
    assert inner["f_ext_in_contact_N"][0] > inner["f_ext_in_contact_N"][1]
    assert r["runs"]["compliant"]["pushes_touched"] == 2  # the tip pushes reached it too


def test_the_two_segment_robot_rests_still_from_power_on(program6):
    c = run_case(RestCase("two-segment", ROBOT), [0], 1.0, 100, program6)
    assert c["passed"] and c["worst_max_excursion_mm"] < 0.5
    assert len(c["seeds"][0]["max_excursion_per_cable_mm"]) == 6


def test_the_board_tools_cover_all_six_cables(program6, config):
    """doctor, tare and calibrate gauges on a six-cable board: every channel checked, every cable's servo tested,
    zeroed and fitted (the simulated gauges' gains are each off by their own error)."""
    from host.board.doctor import timed_run
    from host.board.gauges import SimulatedRig, calibrate_gauges, parse_loads, tare
    from host.firmware.sitl import GaugeRig

    with Sitl(program6, config=config, scenario=GaugeRig()) as sitl, Link(sitl.port) as link:
        link.handshake()
        link.request(params_message(100, sitl.robot.home_cables()))
        report = timed_run(link)
        assert not report.problems, report.problems
        assert [s["servo"] for s in report.data["servos"]] == [1, 2, 3, 4, 5, 6]
        assert all(np.argmax(np.abs(s["delta_N"])) == s["servo"] - 1 for s in report.data["servos"])
        zeroed = tare(link, SimulatedRig(sitl))
        assert len(zeroed.after.zero_counts) == 6 and np.abs(zeroed.check.tension_N).max() < 0.05
        cal = calibrate_gauges(link, SimulatedRig(sitl), parse_loads("0,5N,10N"), say=lambda line: None)
    truth = 50.0 * (1.0 + np.asarray(config.si("sensor.gain_error")))
    assert len(cal.fits) == 6 and not any(f.problems for f in cal.fits)
    assert np.abs(np.array([f.counts_per_N for f in cal.fits]) - truth).max() < 0.2


def test_a_build_of_another_count_than_the_plant_is_refused_in_one_line(config):
    from host.firmware.sitl import SitlError

    with pytest.raises(SitlError, match="the firmware build drives 3 cables, the plant 6"):
        Sitl(build("native"), config=config)


def test_a_recording_through_a_six_cable_board_has_six_columns_of_everything(program6, config, tmp_path):
    """`host collect --port` on a six-cable board: what a real board cannot measure is NaN in six columns, not three
    (the plant's ground-truth fields were sized for three cables, and the recorder refused the rows)."""
    from host.board.serial_plant import SerialPlant
    from host.data.collect import collect
    from host.data.recording import open_recording
    from host.data.surface import TensionBand

    with Sitl(program6, config=config, seed=5) as sitl:
        home = sitl.robot.home_cables()
        plant = SerialPlant(sitl.port, home_mm=home)
        try:
            samples = plant.step(np.tile(home, (50, 1)))
        finally:
            plant.close()
        assert samples.tension.shape == samples.cable.shape == samples.clean().shape == (50, 6)
        assert samples.tip.shape == (50, 3) and np.isnan(samples.tension_true).all()
        collect(tmp_path / "rec", lambda seed, run: SerialPlant(sitl.port, home_mm=home), 8.0,
                TensionBand(5.0, 40.0), progress=False)
    rec = open_recording(tmp_path / "rec")
    assert rec.cables == 6
    command, tension = rec.cable_array("command"), rec.cable_array("tension")
    assert command.shape == tension.shape == (800, 6)
    assert np.isfinite(tension).all() and np.abs(tension - 15.0).max() < 10.0
