"""Gauge calibration end to end: the firmware's gauge parameters (set_params groups, storage, railed thresholds, the
raw reading in telemetry) and `host tare` / `host calibrate gauges` through SITL on robots whose gauges differ from
the firmware's defaults, with the simulator hanging the known loads."""

from __future__ import annotations

import json
import re
import struct
import subprocess
import zlib
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from host.protocol import framing
from host.protocol import messages as pm
from host.protocol.commands import params_message, set_mode
from host.board.gauges import (STANDARD_GRAVITY, CalibrationError, SimulatedRig, board_calibration, calibrate_gauges,
                         calibration_q16, gauge_message, parse_loads, read_gauges, save_calibration, tare)
from host.protocol.link import Link
from host.sim import home_cables, load_config
from host.firmware.sitl import GaugeRig, Sitl

# the firmware's defaults (app.cpp default_params): the simulator's nominal amplifier, and the railed thresholds
DEFAULT_GAIN_Q16, DEFAULT_OFFSET_Q16 = 20 << 16, 200 << 16
DEFAULT_RAIL_LOW, DEFAULT_RAIL_HIGH = 1, 4095 - 64

# gauges far from the firmware's defaults (50 counts per N, zero 200); no drift, so the truth is fixed
ODD_GAUGES = """[sensor]
gain = { value = 40.0, unit = "1/N" }
gain_error = { value = [0.03, -0.05, 0.02], unit = "" }
offset = { value = 350.0, unit = "" }
offset_error = { value = [12.0, -25.0, 40.0], unit = "" }
drift = { value = 0.0, unit = "" }
"""
TRUE_COUNTS_PER_N = 40.0 * (1 + np.array([0.03, -0.05, 0.02]))
TRUE_ZERO = 350.0 + np.array([12.0, -25.0, 40.0])


@pytest.fixture
def odd_robot(tmp_path):
    path = tmp_path / "odd_gauges.toml"
    path.write_text(ODD_GAUGES)
    return path


def _odd_config():
    return load_config().with_overrides({"sensor.gain": (40.0, "1/N"), "sensor.gain_error": ([0.03, -0.05, 0.02], ""),
                                         "sensor.offset": (350.0, ""), "sensor.offset_error": ([12.0, -25.0, 40.0], ""),
                                         "sensor.drift": (0.0, "")})


def _q4(counts) -> np.ndarray:
    return np.round(np.asarray(counts, float) * 16).astype("<u2")


@contextmanager
def _paced(program, mode: str = "idle", rate_hz: int = 100, seed: int = 1, **params):
    """A paced SITL board with the robot's home set (motion group) and `mode` entered."""
    with Sitl(program, rate_hz=rate_hz, seed=seed, paced=True) as sitl, Link(sitl.port) as link:
        sitl.attach(link)
        link.handshake()
        link.request(params_message(rate_hz, sitl.robot.home_cables(), **params))
        set_mode(link, mode)
        yield sitl, link


def _inject(link, sitl, levels_counts, ticks: int) -> list:
    """The converter reads `levels_counts` (3 cables) for about the next `ticks` ticks (at most 40), then the
    simulator again; returns the telemetry through them."""
    link.send(pm.Inject(first_tick=0, adc_q4=np.tile(_q4(levels_counts), (ticks, 1)).tobytes()))
    sitl.advance(ticks + 2)
    return link.telemetry_through(sitl.tick)


# --------------------------------------------------------------------------- loads
def test_loads_are_newtons_or_masses():
    assert [x.newtons for x in parse_loads("0,5,10,20")] == [0, 5, 10, 20]
    assert np.allclose([x.newtons for x in parse_loads("0,0.5,1,2kg")], np.array([0, 0.5, 1, 2]) * STANDARD_GRAVITY)
    assert np.allclose([x.newtons for x in parse_loads("0, 500g, 1 kg, 2kg")], np.array([0, .5, 1, 2]) * 9.80665)
    assert np.allclose([x.newtons for x in parse_loads("1kg", gravity=9.79)], [9.79])
    assert str(parse_loads("0.5kg")[0]) == "0.5 kg (4.9 N)" and str(parse_loads("5")[0]) == "5 N"
    for bad, says in [("0,abc", "is not a load"), ("0,5,10lb", "unknown unit"), ("0,-5,10", "at least 0"),
                      ("0,,5", "separated by commas"), ("0,500g,1kg,2", "a unit on every load")]:
        with pytest.raises(ValueError, match=says):
            parse_loads(bad)


@pytest.mark.parametrize("argv, says", [
    (["calibrate", "gauges", "--port", "sitl", "--loads", "0,10,10"], "2 distinct loads; at least 3"),
    (["calibrate", "gauges", "--port", "sitl", "--loads", "0,5,ten"], "'ten' is not a load"),
    (["calibrate", "gauges", "--port", "/dev/no-such-port", "--loads", "0,5,10"], "does not exist"),
    (["tare", "--port", "/dev/no-such-port"], "does not exist"),
])
def test_bad_calibration_input_is_one_line(argv, says, capsys):
    from host.cli import main

    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0], err


# --------------------------------------------------------------------------- calibration end to end
def test_calibration_through_sitl_recovers_non_default_gauges(program, odd_robot, tmp_path, capsys):
    from host.cli import main

    out = tmp_path / "cal.json"
    assert main(["calibrate", "gauges", "--port", "sitl", "--robot-config", str(odd_robot), "--loads",
                 "0,0.5,1,2kg", "--save", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["board_before"]["gain_counts_per_newton"] == [50.0] * 3  # the firmware's default, not this robot's
    gain = np.array([c["gain_counts_per_newton"] for c in doc["cables"]])
    zero = np.array([c["zero_counts"] for c in doc["cables"]])
    gain_error, zero_error = np.abs(gain / TRUE_COUNTS_PER_N - 1), np.abs(zero - TRUE_ZERO)
    assert gain_error.max() < 0.01 and zero_error.max() < 2.0, (gain_error, zero_error)
    assert all(c["max_residual_N"] < 0.02 for c in doc["cables"]) and not doc["problems"]
    # written and stored: the board reports exactly the fitted calibration, with low rails at half each zero
    gain_q16, offset_q16 = calibration_q16(gain, zero)
    after = doc["board_after"]
    assert doc["saved"] and after["gain_mN_per_count_q16"] == list(gain_q16)
    assert after["offset_counts_q16"] == list(offset_q16)
    assert after["rail_low_counts"] == [int(z // 2) for z in zero] and after["rail_high_counts"] == [DEFAULT_RAIL_HIGH] * 3
    printed = capsys.readouterr().out
    assert "stored on the board" in printed and "residual" in printed


def test_a_saved_calibration_survives_a_restart_and_reads_true_tensions(program, tmp_path):
    flash = tmp_path / "flash.bin"
    with Sitl(program, config=_odd_config(), flash=flash, scenario=GaugeRig(), calibrate=False) as sitl, Link(sitl.port) as link:
        link.handshake()
        rig = SimulatedRig(sitl)
        rig.begin()
        rig.planned(0, parse_loads("10")[0])
        uncalibrated = read_gauges(link, 0.5, 1.0).tension_N[0]
        rig.end()
        cal = calibrate_gauges(link, rig, parse_loads("0,5,10,20"), say=lambda line: None)
        save_calibration(link, cal)
    with Sitl(program, config=_odd_config(), flash=flash, scenario=GaugeRig(), calibrate=False) as sitl, Link(sitl.port) as link:
        hello = link.handshake()
        stored = board_calibration(hello)
        assert stored.gain_q16 == calibration_q16([f.counts_per_N for f in cal.fits], [f.zero_counts for f in cal.fits])[0]
        # a calibration stored alone carries no home: the servos stay off until one is set (app.cpp has_home)
        assert hello.servo == pm.Servo.OFF
        rig = SimulatedRig(sitl)
        rig.begin()
        rig.planned(0, parse_loads("10")[0])
        calibrated = read_gauges(link, 0.5, 1.0).tension_N[0]
        rig.end()
    assert abs(uncalibrated - 10.0) > 1.0  # the default calibration misreads this robot by over a newton ...
    assert abs(calibrated - 10.0) < 0.05, calibrated  # ... the stored one reads the hung load


def test_tare_through_sitl_zeros_each_gauge(program, odd_robot, tmp_path, capsys):
    from host.cli import main

    out = tmp_path / "tare.json"
    assert main(["tare", "--port", "sitl", "--robot-config", str(odd_robot), "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    zero = np.array(doc["board_after"]["offset_counts"])
    assert np.abs(zero - TRUE_ZERO).max() < 1.0, zero
    assert doc["board_after"]["gain_mN_per_count_q16"] == [DEFAULT_GAIN_Q16] * 3  # a tare keeps the gains
    assert np.abs(doc["tension_after_N"]).max() < 0.05  # unloaded cables now read 0 N
    assert doc["board_after"]["rail_low_counts"] == [int(z // 2) for z in zero] and not doc["saved"]
    assert "tension now" in capsys.readouterr().out


def test_tare_and_calibration_refuse_a_board_whose_motion_follows_the_gauges(program):
    with Sitl(program, scenario=GaugeRig()) as sitl, Link(sitl.port) as link:
        link.handshake()
        link.request(params_message(100, sitl.robot.home_cables()))
        set_mode(link, "compliant")
        assert link.request(pm.Tare(log2_samples=10), check=False) == pm.Status.BAD_STATE  # the firmware's own check
        with pytest.raises(CalibrationError, match="compliant mode.*switch it to idle"):
            tare(link, SimulatedRig(sitl))
        with pytest.raises(CalibrationError, match="compliant mode.*switch it to idle"):
            calibrate_gauges(link, SimulatedRig(sitl), parse_loads("0,5,10"))


class WrongMassRig(SimulatedRig):
    """A person who hangs 12 N where the plan says 10 N on cable 2."""

    def planned(self, cable, load):
        super().planned(cable, load)
        if cable == 1 and load.newtons == 10:
            self.loads[cable] = 12.0


def test_a_mislabelled_load_is_refused_with_its_residual(program):
    with Sitl(program, config=_odd_config(), scenario=GaugeRig(), calibrate=False) as sitl, Link(sitl.port) as link:
        link.handshake()
        cal = calibrate_gauges(link, WrongMassRig(sitl), parse_loads("0,5,10,20"), say=lambda line: None)
        assert len(cal.problems) == 1 and cal.problems[0].startswith("cable 2: the reading at 10 N lies")
        assert cal.fits[0].problems == [] and cal.fits[2].problems == []
        with pytest.raises(CalibrationError, match="cable 2"):
            save_calibration(link, cal)
        assert board_calibration(link.handshake()).gain_q16 == (DEFAULT_GAIN_Q16,) * 3  # nothing was written


def test_swapped_gauge_channels_are_named(program):
    config = _odd_config().with_overrides({"wiring.gauge_channel": ([2, 1, 3], "")})
    with Sitl(program, config=config, scenario=GaugeRig(), calibrate=False) as sitl, Link(sitl.port) as link:
        link.handshake()
        cal = calibrate_gauges(link, SimulatedRig(sitl), parse_loads("0,5,10"), say=lambda line: None)
    assert cal.fits[0].problems[0].startswith("cable 1: its gauge did not answer its loads")
    assert "channel 2 did" in cal.fits[0].problems[0] and "channel 1 did" in cal.fits[1].problems[0]
    assert cal.fits[2].problems == []


# --------------------------------------------------------------------------- the firmware's gauge parameters
@pytest.mark.parametrize("change", [
    {"gauge_gain_q16": (0, DEFAULT_GAIN_Q16, DEFAULT_GAIN_Q16)},  # a gain of 0 would blind the over-tension check
    {"gauge_gain_q16": (-DEFAULT_GAIN_Q16,) * 3},
    {"gauge_offset_q16": (16384 << 16,) * 3},
    {"rail_high_counts": (4096,) * 3},  # the high rail cannot be switched off
    {"rail_low_counts": (4095,) * 3},  # low must lie below high
    {"groups": 0},
    {"groups": 4},
])
def test_set_params_refuses_bad_gauge_values(program, change):
    with _paced(program) as (sitl, link):
        good = dict(groups=int(pm.ParamGroup.GAUGES), gauge_gain_q16=(DEFAULT_GAIN_Q16,) * 3,
                    gauge_offset_q16=(DEFAULT_OFFSET_Q16,) * 3, rail_low_counts=(0,) * 3, rail_high_counts=(4095,) * 3)
        assert link.request(pm.SetParams(**good), check=False) == pm.Status.OK
        assert link.request(pm.SetParams(**{**good, **change}), check=False) == pm.Status.BAD_VALUE
        assert board_calibration(link.handshake()).rail_high == (4095,) * 3  # the good one is still in force


def test_gauge_and_motion_settings_are_stored_apart(program, tmp_path):
    flash = tmp_path / "flash.bin"
    gain, offset = calibration_q16([40, 41, 42], [300, 310, 320])
    with Sitl(program, flash=flash) as sitl, Link(sitl.port) as link:
        assert link.handshake().servo == pm.Servo.OFF  # a fresh board: no home, no pulses
        link.request(gauge_message(gain, offset, (150, 155, 160), (4000,) * 3, save=True))
        assert link.handshake().servo == pm.Servo.OFF  # a calibration is no home
    with Sitl(program, flash=flash) as sitl, Link(sitl.port) as link:
        hello = link.handshake()
        assert board_calibration(hello).gain_q16 == gain and hello.servo == pm.Servo.OFF
        home = sitl.robot.home_cables()
        # another calibration in force only (as a tare leaves it), then the motion group saved: the stored
        # calibration stays, and the one in force is not stored with it
        link.request(gauge_message((DEFAULT_GAIN_Q16,) * 3, offset, (1,) * 3, (4031,) * 3, save=False))
        link.request(params_message(100, home, boot_mode="hold", save=True))
    with Sitl(program, flash=flash) as sitl, Link(sitl.port) as link:
        hello = link.handshake()
        cal = board_calibration(hello)
        assert cal.gain_q16 == gain and cal.offset_q16 == offset and cal.rail_low == (150, 155, 160)
        assert hello.mode == pm.Mode.HOLD and hello.servo != pm.Servo.OFF
        set_mode(link, "idle")  # a save erases flash: only in idle or fault
        # motion settings in force only (boot mode idle, as a collection sets them), then a calibration saved
        link.request(params_message(100, home, boot_mode="idle", save=False))
        link.request(gauge_message((DEFAULT_GAIN_Q16,) * 3, offset, (0,) * 3, (4095,) * 3, save=True))
    with Sitl(program, flash=flash) as sitl, Link(sitl.port) as link:
        hello = link.handshake()  # the new calibration, and still the stored motion settings
        assert board_calibration(hello).gain_q16 == (DEFAULT_GAIN_Q16,) * 3 and hello.mode == pm.Mode.HOLD


def _flash_with_record(record: bytes) -> bytes:
    """A SITL flash image (8 sectors of 16 KB) whose parameter slot 0 (sector 6) holds `record`."""
    image = bytearray(b"\xff" * 16384 * 8)
    header = struct.pack("<5I", 0x4D524150, 1, len(record), zlib.crc32(record), 0xFFFFFFFF) + b"\xff" * 44
    image[6 * 16384:6 * 16384 + 64 + len(record)] = header + record
    return bytes(image)


def test_a_version_2_parameter_record_is_read_after_the_update(program, tmp_path):
    # firmware 0.5's record: version 2, no railed thresholds; boot mode hold at the robot's own home (a home away
    # from where the robot sits would over-tension it within a few ticks and latch a fault, racing the handshake),
    # and its own calibration
    home_nm = [int(round(v * 1e6)) for v in home_cables(load_config())]
    record = struct.pack("<I3iiiii3iiHHBBHi3i3i", 2, 0, 0, 0, 327, 200000, 0, 60000000, *home_nm,
                         65000, 20, 1, 3, 0, 10, 500, 25 << 16, 26 << 16, 27 << 16, 210 << 16, 220 << 16,
                         230 << 16)
    assert len(record) == 84  # app.h kParamsV2Bytes
    flash = tmp_path / "flash.bin"
    flash.write_bytes(_flash_with_record(record))
    with Sitl(program, flash=flash) as sitl, Link(sitl.port) as link:
        hello = link.handshake()
        cal = board_calibration(hello)
    assert cal.gain_q16 == (25 << 16, 26 << 16, 27 << 16) and cal.offset_q16 == (210 << 16, 220 << 16, 230 << 16)
    assert cal.rail_low == (DEFAULT_RAIL_LOW,) * 3 and cal.rail_high == (DEFAULT_RAIL_HIGH,) * 3
    assert hello.mode == pm.Mode.HOLD and hello.servo != pm.Servo.OFF  # its home kept: the servos run


@pytest.mark.parametrize("torn", [False, True])
def test_a_power_cut_at_every_write_of_a_parameter_save_boots_a_whole_record(program, torn):
    r = subprocess.run([str(program), "powercut-params"] + (["--torn"] if torn else []), capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    rows = [tuple(int(v) for v in line.split()) for line in r.stdout.splitlines()]
    # record A: gain 20 mN/count, home 20 mm, low rail 50; the calibration B alone over it: gain 25, low rail 90
    a, merged = (20 << 16, 20000000, 1, 50), (25 << 16, 20000000, 1, 90)
    booted = [row[2:] for row in rows]
    assert set(booted) <= {a, merged}  # never the defaults, never half of each
    switch = booted.index(merged)
    assert all(b == a for b in booted[:switch]) and all(b == merged for b in booted[switch:])
    assert len(rows) >= 3 and switch >= 2  # an erase and two writes: each cut once; B only once its header is in


# --------------------------------------------------------------------------- railed thresholds, raw reading
def test_a_gauge_at_0_v_faults_collect_and_compliant_but_not_idle(program):
    with _paced(program, "idle") as (sitl, link):
        link.send(pm.Inject(first_tick=0, adc_q4=np.tile(_q4([0.0, 1200.0, 1200.0]), (40, 1)).tobytes()))
        sitl.advance(30)  # cable 1 has read 0 counts for 300 ms: an amplifier whose zero is 0 V, or a dead gauge
        tel = link.telemetry_through(sitl.tick)
        assert all(t.mode == pm.Mode.IDLE and not t.faults & pm.Fault.SENSOR for t in tel[-30:])
        entered = sitl.tick
        set_mode(link, "compliant")
        sitl.advance(3)
        after = [t for t in link.telemetry_through(sitl.tick) if t.tick > entered]
        assert after[0].mode == pm.Mode.FAULT and after[0].faults & pm.Fault.SENSOR  # at the first compliant tick


def test_the_railed_thresholds_are_parameters(program):
    with _paced(program, "idle") as (sitl, link):
        # the new high default, 4031 of 4095: 4040 counts latch the fault within 10 ms, in idle too
        tel = _inject(link, sitl, [4040.0, 1200.0, 1200.0], 5)
        assert tel[-1].mode == pm.Mode.FAULT and tel[-1].faults & pm.Fault.SENSOR
        link.request(pm.ClearFault())
        # low rail 100 counts on every cable: 50 counts in compliant mode latch it
        link.request(gauge_message((DEFAULT_GAIN_Q16,) * 3, (DEFAULT_OFFSET_Q16,) * 3, (100,) * 3, (4095,) * 3, False))
        set_mode(link, "compliant")
        tel = _inject(link, sitl, [1200.0, 50.0, 1200.0], 5)
        assert tel[-1].mode == pm.Mode.FAULT and tel[-1].faults & pm.Fault.SENSOR
        link.request(pm.ClearFault())
        # low rail off (an amplifier whose zero is 0 V): 0 counts in compliant mode are no sensor fault
        link.request(gauge_message((DEFAULT_GAIN_Q16,) * 3, (0,) * 3, (0,) * 3, (4095,) * 3, False))
        set_mode(link, "compliant")
        tel = _inject(link, sitl, [0.0, 1200.0, 1200.0], 30)
        assert all(not t.faults & pm.Fault.SENSOR for t in tel[-28:]) and tel[-1].mode == pm.Mode.COMPLIANT


def test_telemetry_reports_the_raw_gauge_reading(program):
    with _paced(program, "idle") as (sitl, link):
        gain, offset = calibration_q16([40.0, 40.0, 40.0], [300.0, 300.0, 300.0])
        link.request(gauge_message(gain, offset, (1,) * 3, (4031,) * 3, False))
        levels = [1234.0, 567.0, 3000.0]
        link.send(pm.Inject(first_tick=0, adc_q4=np.tile(_q4(levels), (40, 1)).tobytes()))
        sitl.advance(30)  # inside the 40 injected ticks: the filter has long settled on the levels
        last = link.telemetry_through(sitl.tick)[-1]
    assert list(last.gauge_q2) == [4 * v for v in levels]  # settled: the filtered counts exactly, before calibration
    assert np.allclose(np.array(last.tension_mN), (np.array(levels) - 300.0) * 25.0, atol=1)


def test_a_recording_through_a_board_carries_its_calibration(program, tmp_path):
    from host.data.collect import collect
    from host.data.recording import open_recording
    from host.board.serial_plant import SerialPlant
    from host.data.surface import TensionBand

    with Sitl(program, seed=3) as sitl:
        robot = sitl.robot  # the board calibrated to this robot's own gauges, in force (not stored)
        gain, offset = calibration_q16(robot.gain_true, robot.offset_true)
        with Link(sitl.port) as link:
            link.handshake()
            link.request(gauge_message(gain, offset, (100,) * 3, (4031,) * 3, False))
        plants = []

        def factory(seed, run):
            plants.append(SerialPlant(sitl.port, home_mm=robot.home_cables()))
            return plants[-1]

        plant = SerialPlant(sitl.port, home_mm=robot.home_cables())
        try:
            samples = plant.step(np.tile(robot.home_cables(), (100, 1)))
        finally:
            plant.close()
        collect(tmp_path / "rec", factory, 10.0, TensionBand(5.0, 40.0), progress=False)
    rec = open_recording(tmp_path / "rec")
    meta = rec.meta["plant"]["calibration"]
    assert meta["source"] == "board" and meta["gain_mN_per_count_q16"] == list(gain)
    assert rec.meta["runs"][0]["calibration"] == meta  # and each run its own (a resume may follow a new tare)
    assert np.allclose(meta["gain_counts_per_newton"], robot.gain_true, rtol=1e-4)
    assert np.allclose(meta["offset_counts"], robot.offset_true, atol=1e-4)
    # the raw column is the board's filtered reading, consistent with its tension under its calibration (0.25
    # counts of Q2 steps, 1 mN of rounding), not a reading made up from the tension with the default amplifier
    expected = samples.tension * robot.gain_true + robot.offset_true
    assert np.abs(samples.adc - expected).max() < 0.2
    assert np.abs(samples.adc - (samples.tension * 50 + 200)).max() > 3.0


def test_telemetry_with_the_raw_reading_still_fits_the_link_every_tick():
    # the raw reading adds 6 bytes to every telemetry frame: at the boards' control rate, one frame a tick (the
    # default divider 1) must still fit the UART (8N1: 10 bits a byte), COBS and delimiter included
    config = (Path(__file__).resolve().parent.parent / "firmware/src/stm32/board_config.h").read_text()
    rate_hz = int(re.search(r"kControlRateHz = (\d+);", config).group(1))
    ones = {name: (2 ** 31 - 1,) * 3 for name in ("command_nm", "position_nm", "tension_mN", "f_int_mN", "f_ext_mN")}
    worst = pm.Telemetry(tick=2 ** 32 - 1, mode=4, faults=0xFFFF, loop_cycles=2 ** 32 - 1, overruns=0xFFFF,
                         bad_frames=0xFFFF, queued=0xFFFF, servo=2, gauge_q2=(0xFFFF,) * 3, **ones)
    frame = framing.encode(pm.Telemetry.ID, 255, worst.pack())
    assert len(frame) * 10 * rate_hz <= pm.LINK_BAUD, (len(frame), rate_hz, pm.LINK_BAUD)


def test_interactive_calibration_asks_for_each_load(program, odd_robot, tmp_path):
    # no --loads: each load is typed as it is hung (SITL hangs what is typed); a typo is asked again, Enter alone
    # ends a cable
    answers = "0\n5\n10 lbs\n10\n20\n\n" + "0\n0.5kg\n1kg\n2 kg\n\n" + "0\n500g\n1000g\n2000g\n\n"
    out = tmp_path / "cal.json"
    r = subprocess.run([str(Path(__file__).resolve().parent.parent / ".venv/bin/host"), "calibrate", "gauges",
                        "--port", "sitl", "--robot-config", str(odd_robot), "--json", str(out)],
                       input=answers, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.count("the load hanging now") == 16 and "unknown unit 'lbs'" in r.stdout
    doc = json.loads(out.read_text())
    assert [len(c["points"]) for c in doc["cables"]] == [4, 4, 4] and not doc["saved"]
    gain = np.array([c["gain_counts_per_newton"] for c in doc["cables"]])
    assert np.abs(gain / TRUE_COUNTS_PER_N - 1).max() < 0.01
    # stdin ends before the calibration does: one line, no traceback
    r = subprocess.run([str(Path(__file__).resolve().parent.parent / ".venv/bin/host"), "calibrate", "gauges",
                        "--port", "sitl"], input="0\n5\n", capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        "host: error: no answer on standard input: run this at a terminal, or answer each prompt with a line (Enter)"]


def test_a_tare_with_the_cables_still_hooked_says_how_far_it_moved_each_zero(program):
    from host.board.gauges import TARE_SHIFT_N, tare

    class StillHooked:  # the owner forgot to unhook the cables: the gauges read the robot's pretension
        def unloaded(self):
            pass

        def end(self):
            pass

    with Sitl(program, scenario=GaugeRig(), calibrate=False) as sitl, Link(sitl.port) as link:
        link.handshake()
        result = tare(link, StillHooked())
    moved = [w for w in result.warnings if "the tare moved cable" in w]
    assert len(moved) == 3 and all("reads" in w and "N low" in w for w in moved), result.warnings
    shift = (result.after.zero_counts - result.before.zero_counts) / result.before.counts_per_N
    assert np.all(shift > TARE_SHIFT_N)  # the pretension, taken for zero
