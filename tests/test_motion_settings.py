"""Motion settings from the command line and the serial plant: home per cable, travel and speed reach the board,
--save on a board needs an explicit home, and bad values are one line. Boards are SITL on a pty, which the host
treats as any serial port (only the word 'sitl' lets it use the simulator's home)."""

from __future__ import annotations

import numpy as np
import pytest

from host.protocol import messages as pm
from host.cli import main
from host.protocol.commands import params_message, set_mode
from host.protocol.link import Link, LinkError
from host.board.serial_plant import SerialPlant
from host.firmware.sitl import Sitl

BAD = [
    (["run", "idle", "--port", "sitl", "--home", "1,2"], "--home gives 2 values; this robot has 3 cables"),
    (["run", "idle", "--port", "sitl", "--home", "nan"], "home must be A,B,C"),
    (["run", "idle", "--port", "sitl", "--travel", "10,5"], "travel must be MIN,MAX in mm with 0 <= MIN < MAX"),
    (["run", "idle", "--port", "sitl", "--travel=-1,50"], "travel must be MIN,MAX in mm with 0 <= MIN < MAX"),
    (["run", "idle", "--port", "sitl", "--travel", "5"], "travel must be MIN,MAX"),
    (["run", "idle", "--port", "sitl", "--home", "70", "--travel", "0,60"], "the home of cable 1, 2, 3 (70, 70, 70 mm)"),
    (["run", "idle", "--port", "sitl", "--home", "14,80,14"], "the home of cable 2 (80 mm) lies outside"),
    (["run", "idle", "--port", "sitl", "--speed", "0"], "must be positive"),
    (["run", "idle", "--port", "sitl", "--speed", "5000"], "speed must be above 0 and at most 1000 mm/s"),
    (["collect", "--out", "r", "--minutes", "1", "--home", "14.5"], "they need --port"),
    (["collect", "--out", "r", "--minutes", "1", "--port", "sitl", "--travel", "9,3"], "travel must be"),
]


@pytest.mark.parametrize("argv,message", BAD, ids=[f"#{k}" for k in range(len(BAD))])
def test_bad_motion_settings_are_one_line(argv, message, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own errors: usage, then one error line
        code = exc.code
    err = capsys.readouterr().err
    lines = [row for row in err.splitlines() if "error" in row]
    assert code not in (0, None)
    assert len(lines) == 1 and message in lines[0], err
    assert "Traceback" not in err


def _one_line_error(argv, capsys) -> str:
    capsys.readouterr()
    assert main(argv) != 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return err


def test_save_on_a_board_needs_an_explicit_home_and_stores_it(program, tmp_path, capsys):
    flash = tmp_path / "flash.bin"
    home = "13.5,14,14.75"
    with Sitl(program, flash=flash) as sitl:
        err = _one_line_error(["run", "idle", "--port", sitl.port, "--save"], capsys)
        assert "--save on a board needs --home A,B,C" in err
        with Link(sitl.port) as link:
            assert link.handshake().servo == pm.Servo.OFF  # nothing was sent
        err = _one_line_error(["run", "compliant", "--port", sitl.port], capsys)
        assert "no home pose stored, so its servos are off: give --home" in err
        assert main(["run", "idle", "--port", sitl.port, "--home", home, "--travel", "5,50", "--speed", "10",
                     "--save"]) == 0
    with Sitl(program, flash=flash) as sitl, Link(sitl.port) as link:  # power cycle: pulses at the stored home
        assert link.handshake().servo == pm.Servo.ON
        t = link.wait_telemetry(3)[-1]
        assert t.command_nm == (13_500_000, 14_000_000, 14_750_000)
        # the stored travel: collect setpoints outside it are clamped to 5..50 mm
        set_mode(link, "collect")
        link.send(pm.Setpoints(first_tick=0, q_nm=np.array([[13_500_000, 14_000_000, 4_000_000]] * 5,
                                                            "<i4").tobytes()))
        collected = [f for f in link.wait_telemetry(5, timeout=30) if f.mode == pm.Mode.COLLECT]
        assert collected and collected[-1].command_nm == (13_500_000, 14_000_000, 5_000_000)


def test_a_save_while_compliant_is_refused_and_run_idle_saves_after_going_idle(program, tmp_path, capsys):
    flash = tmp_path / "flash.bin"
    with Sitl(program, flash=flash) as sitl:
        with Link(sitl.port) as link:
            link.handshake()
            link.request(params_message(100, sitl.robot.home_cables()))
            set_mode(link, "compliant")
        before = flash.read_bytes()  # SITL's board as calibrated from its plant
        err = _one_line_error(["run", "compliant", "--port", sitl.port, "--home", "14", "--save", "--boot"], capsys)
        assert "the board is in compliant mode: switch it to idle" in err and "before saving the parameters" in err
        assert flash.read_bytes() == before  # nothing written
        assert main(["run", "idle", "--port", sitl.port, "--home", "14", "--save"]) == 0
        with Link(sitl.port) as link:
            assert link.handshake().mode == pm.Mode.IDLE
    with Sitl(program, flash=flash) as sitl, Link(sitl.port) as link:
        assert link.handshake().servo == pm.Servo.ON
        assert link.wait_telemetry(2)[-1].command_nm == (14_000_000,) * 3


def _before_collect(frames) -> pm.Telemetry:
    """The last frame before the first collect-mode one."""
    first = next(k for k, f in enumerate(frames) if f.mode == pm.Mode.COLLECT)
    return frames[first - 1]


def test_the_serial_plant_sends_home_travel_and_speed_and_uses_the_boards_own_home(program):
    with Sitl(program) as sitl:
        with pytest.raises(LinkError, match="the board shows no home pose .* give --home A,B,C"):
            SerialPlant(sitl.port)  # a fresh board: no home, and the simulator's guess is no robot's
        home = sitl.robot.home_cables() + np.array([0.4, 0.0, -0.4])
        plant = SerialPlant(sitl.port, home_mm=home, q_range_mm=(5.0, 40.0), max_speed_mm_s=8.0)
        try:
            assert np.allclose(plant.home_cables(), home)
            plant.step(np.tile(home, (10, 1)))
        finally:
            plant.close()
        # another home, 1 mm away: idle ramps there (0.5 s at 2 mm/s), and collect starts only once it has arrived
        moved = home + np.array([1.0, 0.0, 0.0])
        plant = SerialPlant(sitl.port, home_mm=moved)
        try:
            plant.step(np.tile(moved, (10, 1)))
            frames = plant.link.snapshot()
            assert any(f.servo == pm.Servo.RAMP for f in frames)
            last = _before_collect(frames)
            assert last.mode == pm.Mode.IDLE and last.servo == pm.Servo.ON
            assert np.array_equal(last.command_nm, np.round(moved * 1e6))
        finally:
            plant.close()
        plant = SerialPlant(sitl.port)  # no home given: the board's own (left in hold: it goes idle, home, first)
        try:
            assert np.allclose(plant.home_cables(), moved)
        finally:
            plant.close()
