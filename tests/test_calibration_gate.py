"""A board whose gauges were never calibrated does not comply; SITL calibrates its board from the plant's own.

F_ext read through a nominal amplifier is no measurement of the robot: a plant with 40 counts/N and a zero of 300
counts, read as the simulator's 50 counts/N at 200, shows 0.8 T + 2 N, a standing force that only a wide deadband
hides (issue 23). So the firmware refuses compliant mode until a tare or a calibration has set the gauges, and the
host says which step is missing.
"""

import numpy as np

from host.board.gauges import calibration_q16
from host.firmware.sitl import Sitl, Trace
from host.plant.springs import SpringRobot
from host.protocol import messages as pm
from host.protocol.commands import params_message
from host.protocol.link import Link

HOME = (14.0, 14.5, 13.8)


def test_an_uncalibrated_board_refuses_compliant_until_a_tare(program):
    with Sitl(program, paced=True, calibrate=False) as sitl, Link(sitl.port) as link:
        sitl.attach(link)
        assert link.handshake().gauges_set == 0
        link.request(params_message(100, HOME))
        assert link.request(pm.SetMode(mode=int(pm.Mode.COMPLIANT)), check=False) == pm.Status.UNCALIBRATED
        assert link.request(pm.SetMode(mode=int(pm.Mode.COLLECT)), check=False) == pm.Status.OK  # collect is allowed
        link.request(pm.SetMode(mode=int(pm.Mode.IDLE)))
        link.request(pm.Tare(log2_samples=10))
        sitl.advance(10)  # 1024 samples at 20 kHz: 5.1 ticks at 100 Hz
        assert link.handshake().gauges_set == 1
        assert link.request(pm.SetMode(mode=int(pm.Mode.COMPLIANT)), check=False) == pm.Status.OK


def test_a_stored_compliant_boot_without_calibration_comes_up_idle(program, tmp_path):
    flash = tmp_path / "flash.bin"
    with Sitl(program, paced=True, calibrate=False, flash=flash) as sitl, Link(sitl.port) as link:
        sitl.attach(link)
        link.handshake()
        link.request(params_message(100, HOME, boot_mode="compliant", save=True))
    with Sitl(program, paced=True, calibrate=False, flash=flash) as sitl, Link(sitl.port) as link:
        sitl.attach(link)
        hello = link.handshake()
    assert hello.mode == pm.Mode.IDLE and hello.gauges_set == 0 and hello.servo != pm.Servo.OFF


def test_the_host_names_the_missing_step_in_one_line(program, capsys):
    from host.cli import main

    with Sitl(program, calibrate=False) as sitl:
        code = main(["run", "compliant", "--port", sitl.port, "--home", ",".join(map(str, HOME))])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    assert "calibrate gauges" in err and "tare" in err


def test_sitl_reads_another_plants_amplifier_as_the_plant_states_it(program):
    """40 counts/N at 300 counts: calibrated from the plant, the board's tension is the true one at rest."""
    plant = SpringRobot(gain=40.0, offset=300.0, gain_error=(0.0, 0.0, 0.0), offset_error=(0.0, 0.0, 0.0))
    trace = Trace()
    with Sitl(program, paced=True, plant=plant, scenario=trace) as sitl, Link(sitl.port) as link:
        assert sitl.calibration.startswith("gauges calibrated from the plant: 40 counts/N at 300 counts")
        sitl.attach(link)
        hello = link.handshake()
        link.request(params_message(100, plant.home_cables()))
        sitl.advance(300)  # the board's filter settles (time constant 256 samples)
        frame = link.telemetry_through(sitl.tick)[-1]
    assert (tuple(hello.gauge_gain_q16), tuple(hello.gauge_offset_q16)) == calibration_q16([40.0] * 3, [300.0] * 3)
    true = np.array([r[1] for r in trace.rows if r[0] == frame.tick - 1][0])
    np.testing.assert_allclose(np.asarray(frame.tension_mN) / 1e3, true, atol=0.2)  # 0.8 T + 2 N would be ~1 N off
