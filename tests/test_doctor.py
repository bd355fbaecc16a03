"""`host doctor` against SITL boards: a healthy robot passes; swapped gauge channels, dead gauges, a reversed servo,
noisy gauges, overruns and a board that is not ready are each found and named; the simulated wiring faults."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from host.protocol import messages as pm
from host.cli import main
from host.protocol.commands import params_message, set_mode, wait_at_home
from host.board.doctor import Doctor, DoctorSettings
from host.protocol.link import Link
from host.sim import load_config
from host.sim.config import ConfigError
from host.sim.robot import home_cables
from host.firmware.sitl import Scenario, Sitl, Wiring


def _park(port: str, home_mm) -> None:
    """What an owner does once before the doctor: give the board its home pose (its servos are off until then)."""
    with Link(port) as link:
        hello = link.handshake()
        link.request(params_message(hello.control_rate_hz, home_mm))
        wait_at_home(link, home_mm, 20.0)


def _doctor(port: str, tmp_path, capsys, *args) -> tuple[int, dict, list[str]]:
    """Exit code, the JSON report, the problem lines printed."""
    path = tmp_path / "doctor.json"
    rc = main(["doctor", "--port", port, "--json", str(path), *args])
    out = capsys.readouterr().out
    report = json.loads(path.read_text())
    printed = [line[len("problem: "):] for line in out.splitlines() if line.startswith("problem: ")]
    assert printed == report["problems"]  # the table's lines and the JSON agree
    return rc, report, printed


def _check(program, tmp_path, capsys, robot_toml: str = "", scenario=None, home=True, *args):
    config_path = tmp_path / "robot.toml"
    config_path.write_text(robot_toml)
    with Sitl(program, config=load_config(config_path), scenario=scenario) as sitl:
        if home:
            _park(sitl.port, sitl.robot.home_cables())
        return _doctor(sitl.port, tmp_path, capsys, *args)


def test_a_healthy_robot_passes(program, tmp_path, capsys):
    rc, report, problems = _check(program, tmp_path, capsys)
    assert rc == 0 and problems == [] and report["ok"]
    delta = np.array([s["delta_N"] for s in report["servos"]])  # row: the servo moved, column: the channel
    assert np.all(np.diag(delta) > 2.0)  # taking up a cable by 0.4 mm raises its own tension by ~4 N
    assert np.all(np.abs(delta[~np.eye(3, dtype=bool)]) < 1.0)  # and barely the others
    assert not any(c["constant"] for c in report["rest"])
    # the gauges' noise as the sensor model makes it (host/sim/robot.toml [sensor]): 6 counts rms per 20 kHz sample
    # through the firmware's 255/256 filter, sd 0.27 counts = 5.3 mN at 50 counts/N; the doctor's estimate, from
    # second differences 20 ms (400 samples, correlation rho = a^400 = 0.21) apart, sees sqrt((6 - 8 rho + 2 rho^2)
    # / 6) = 0.86 of it: 4.6 mN (measured: 4.2-4.8 mN). +-50 %: the median of ~100 second differences of a 1 mN
    # telemetry has a relative sd of ~15 %; outside it, a forgotten sqrt(6) (11 mN) or the unfiltered noise.
    cfg = load_config()
    a = 1 - 2.0 ** -cfg.si("sensor.filter_shift")
    sd = np.sqrt((cfg.si("sensor.noise") ** 2 + 1 / 12) * (1 - a) / (1 + a)) / cfg.si("sensor.gain")
    rho = a ** round(0.020 * cfg.si("sensor.sample_rate"))
    expected = sd * np.sqrt((6 - 8 * rho + 2 * rho ** 2) / 6)
    assert expected == pytest.approx(0.0046, abs=1e-4)
    assert all(c["noise_N"] == pytest.approx(expected, rel=0.5) for c in report["rest"]), report["rest"]
    assert report["loop"]["overruns"] == 0 and report["mode"] == "idle" and report["servo"] == "on"


def test_doctor_parks_the_sitl_it_starts_and_passes(tmp_path, capsys):
    rc, report, problems = _doctor("sitl", tmp_path, capsys)
    assert rc == 0 and problems == [] and report["home_mm"] == pytest.approx(list(home_cables(load_config())))


def test_swapped_gauge_channels_are_named(program, tmp_path, capsys):
    rc, _, problems = _check(program, tmp_path, capsys, '[wiring]\ngauge_channel = { value = [2, 1, 3], unit = "" }\n')
    assert rc == 1
    assert [p.split(" (")[0] for p in problems] == ["cable 1's gauge answers on channel 2: channels swapped",
                                                    "cable 2's gauge answers on channel 1: channels swapped"]


@pytest.mark.parametrize("stuck, channel, lines", [
    # a broken wire to ground: idle tolerates a reading of 0 (a 0 V amplifier zero), collect would latch on it
    ([-1, 0, -1], 2, ["channel 2 reads a constant 0 counts: dead gauge or wiring",
                   "the servo test did not run: collect mode would latch a sensor fault on the railed channel 2"]),
    # a dead amplifier stage at mid-scale: nothing latches, and servo 3's move reaches no gauge
    ([-1, -1, 1800], 3, ["channel 3 reads a constant 1800 counts: dead gauge or wiring",
                      "servo 3 moves no gauge"]),
])
def test_a_dead_gauge_is_named(program, tmp_path, capsys, stuck, channel, lines):
    rc, report, problems = _check(program, tmp_path, capsys, f'[wiring]\nstuck_counts = {{ value = {stuck}, unit = "" }}\n')
    assert rc == 1 and len(problems) == len(lines)
    for line, expected in zip(problems, lines):
        assert line.startswith(expected), line
    assert [c["channel"] for c in report["rest"] if c["constant"]] == [channel]


def test_a_reversed_servo_is_named_through_host_sitl(program, tmp_path, capsys):
    """The wiring from a --robot-config file, as `host sitl` runs it for any host command."""
    config_path = tmp_path / "reversed.toml"
    config_path.write_text('[wiring]\nservo_direction = { value = [1, 1, -1], unit = "" }\n')
    # its output goes to files, not pipes: a pipe nobody drains fills up and blocks the process, Ctrl-C included
    out_path, err_path = tmp_path / "sitl.out", tmp_path / "sitl.err"
    with open(out_path, "w") as out, open(err_path, "w") as err:
        # SIGINT back to its default in the child: a shell that starts the tests in the background (CI under nohup
        # and &) hands every child SIGINT ignored, and Python then never raises KeyboardInterrupt for Ctrl-C
        proc = subprocess.Popen([sys.executable, "-m", "host.cli", "sitl", "--robot-config", str(config_path)],
                                stdout=out, stderr=err, text=True, cwd=os.getcwd(),
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 120  # a loaded machine: the banner follows the build check and the start
        while " on /dev/" not in out_path.read_text() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        banner = out_path.read_text().splitlines()[0] if out_path.read_text() else ""
        assert " on /dev/" in banner, banner + err_path.read_text()
        port = banner.split(" on ")[1].split()[0]
        _park(port, home_cables(load_config(config_path)))
        rc, report, problems = _doctor(port, tmp_path, capsys)
    finally:
        proc.send_signal(signal.SIGINT)  # host sitl stops on Ctrl-C and closes its firmware
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise AssertionError("host sitl did not stop within 60 s of Ctrl-C") from None
    assert rc == 1
    assert [p.split(" (")[0] for p in problems] == ["servo 3 moves the wrong way: reversed servo or horn"]
    assert report["servos"][2]["delta_N"][2] < -2.0  # its own gauge, the wrong sign


def test_noisy_gauges_are_named(program, tmp_path, capsys):
    rc, _, problems = _check(program, tmp_path, capsys, '[sensor]\nnoise = { value = 400.0, unit = "" }\n')
    assert rc == 1
    assert [p.split(" (")[0] for p in problems] == [f"channel {k} is noisy at rest" for k in (1, 2, 3)]


def test_overruns_and_a_board_in_another_mode_are_named(program, tmp_path, capsys):
    class LateTicks(Scenario):
        def overrun(self, tick):
            return tick in (50, 51, 52)  # three late ticks, below the firmware's fault limit of 10

    with Sitl(program, scenario=LateTicks()) as sitl:
        _park(sitl.port, sitl.robot.home_cables())
        with Link(sitl.port) as link:
            link.handshake()
            set_mode(link, "hold")
        rc, report, problems = _doctor(sitl.port, tmp_path, capsys)
    assert rc == 1 and report["loop"]["overruns"] == 3
    assert problems[0].startswith("the board is in hold mode, so the servo test did not run: put it in idle first")
    assert problems[1].startswith("3 control ticks started late")
    assert len(problems) == 2 and "servos" not in report


def test_a_board_without_a_home_is_told_how_to_set_one(program, tmp_path, capsys):
    rc, report, problems = _check(program, tmp_path, capsys, "", None, False)
    assert rc == 1 and report["servo"] == "off"
    assert problems == [p for p in problems if "no home pose stored" in p and "--home A,B,C --save" in p]
    assert len(problems) == 1


def test_the_servo_test_stops_when_a_tension_rises_too_far(program):
    with Sitl(program) as sitl:
        home = sitl.robot.home_cables()
        _park(sitl.port, home)
        with Link(sitl.port) as link:
            link.handshake()
            report = Doctor(link, DoctorSettings(max_rise_N=1.0)).run()
            wait_at_home(link, home, 20.0)  # idle takes the cable back at the firmware's ramp speed
            after = link.wait_telemetry(5)[-1]
    assert any(p.startswith("channel 1 rose") and "servo 1" in p and "stopped" in p for p in report.problems)
    assert report.data["servos"] == []  # stopped during the first servo's take-up: nothing judged
    assert after.mode == pm.Mode.IDLE and np.allclose(np.asarray(after.command_nm) / 1e6, home, atol=1e-6)


@pytest.mark.parametrize("text, fragment", [
    ('[wiring]\ngauge_channel = { value = [1, 1, 3], unit = "" }\n', "wiring.gauge_channel"),
    ('[wiring]\nstuck_counts = { value = [-1, 12.5, -1], unit = "" }\n', "wiring.stuck_counts"),
    ('[wiring]\nstuck_counts = { value = [-1, 5000, -1], unit = "" }\n', "0..4095"),
    ('[wiring]\nservo_direction = { value = [1, 0, 1], unit = "" }\n', "wiring.servo_direction"),
])
def test_bad_wiring_is_rejected_naming_the_key(tmp_path, text, fragment):
    path = tmp_path / "robot.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=fragment.replace(".", r"\.")):
        load_config(path)


def test_the_default_wiring_changes_nothing(default_config, tmp_path):
    assert "wiring" not in default_config.as_document()  # recordings of the default robot stay as they were
    wiring = Wiring.from_config(default_config)
    raw = np.arange(60, dtype="<u2").reshape(20, 3)
    assert wiring.default and wiring.channels(raw) is raw
    command = np.array([14.0, 15.0, 16.0])
    assert wiring.cables(command) is command
    path = tmp_path / "faulty.toml"
    path.write_text('[wiring]\ngauge_channel = { value = [3, 1, 2], unit = "" }\n'
                    'stuck_counts = { value = [-1, 7, -1], unit = "" }\n'
                    'servo_direction = { value = [-1, 1, 1], unit = "" }\n')
    faulty = Wiring.from_config(load_config(path))
    out = faulty.channels(raw)
    assert np.array_equal(out[:, 2], raw[:, 0]) and np.array_equal(out[:, 0], raw[:, 1]) and np.all(out[:, 1] == 7)
    pivot = faulty.pivot_mm[0]
    assert np.allclose(faulty.cables(command), [2 * pivot - 14.0, 15.0, 16.0])
