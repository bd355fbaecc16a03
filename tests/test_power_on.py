"""Safe power-on of servos without position feedback, in paced SITL: no pulses until a home pose is known, the first
pulse at the stored home, and the firmware's own moves (idle to home) ramped at 2 mm/s at most."""

from __future__ import annotations

import numpy as np
import pytest

from host import limits
from host.protocol import messages as pm
from host.protocol.commands import params_message, set_mode
from host.protocol.link import Link, LinkError
from host.firmware.sitl import Sitl, Trace

RATE = 100
RAMP_NM_PER_TICK = limits.RAMP_SPEED_NM_S // RATE  # the firmware's ramp speed


class Pulses(Trace):
    """Trace rows plus whether the firmware drove the servos in each tick."""

    sitl = None

    def __init__(self):
        super().__init__()
        self.pulses: list[bool] = []

    def record(self, tick, samples, command_nm, mode, faults):
        super().record(tick, samples, command_nm, mode, faults)
        self.pulses.append(self.sitl.pulses)


def _board(program, flash=None, trace=None):
    # calibrate=False: a new board, and no message before the ones each test counts from power-on
    sitl = Sitl(program, rate_hz=RATE, paced=True, flash=flash, scenario=trace, calibrate=False)
    if trace is not None:
        trace.sitl = sitl
    link = Link(sitl.port)
    sitl.attach(link)
    return sitl, link


def _commands_nm(frames) -> np.ndarray:
    return np.array([t.command_nm for t in frames], np.int64)


def test_a_board_without_a_stored_home_sends_no_pulses_and_allows_only_idle(program):
    trace = Pulses()
    sitl, link = _board(program, trace=trace)
    with sitl, link:
        assert link.handshake().servo == pm.Servo.OFF
        sitl.advance(20)
        assert trace.pulses and not any(trace.pulses)
        assert {t.servo for t in link.telemetry_through(sitl.tick)} == {pm.Servo.OFF}
        for mode in (pm.Mode.COLLECT, pm.Mode.COMPLIANT, pm.Mode.HOLD):
            assert link.request(pm.SetMode(mode=int(mode)), check=False) == pm.Status.NO_HOME
        assert link.request(pm.SetMode(mode=int(pm.Mode.IDLE)), check=False) == pm.Status.OK
        with pytest.raises(LinkError, match="no home pose stored, so its servos are off"):
            set_mode(link, "compliant")
        # a home pose (not stored): the pulses start at it, not at the default home and not by a ramp
        home = sitl.robot.home_cables() + np.array([0.5, -0.3, 0.2])
        link.request(params_message(RATE, home))
        sitl.advance(5)
        first = trace.pulses.index(True)
        assert np.allclose(trace.rows[first][5], home, atol=1e-6)
        assert all(trace.pulses[first:])
        assert link.telemetry_through(sitl.tick)[-1].servo == pm.Servo.ON
        link.request(pm.Tare(log2_samples=10))  # a new board's gauges (see test_calibration_gate.py)
        sitl.advance(8)  # 1024 samples: 5.1 ticks
        set_mode(link, "compliant")  # now allowed


def test_power_on_starts_at_the_stored_home_and_an_unsaved_home_is_forgotten(program, tmp_path):
    flash = tmp_path / "flash.bin"
    sitl, link = _board(program, flash)
    with sitl, link:
        link.handshake()
        home = sitl.robot.home_cables() + np.array([1.0, -1.0, 0.5])
        link.request(params_message(RATE, home, save=True))
        sitl.advance(3)
    trace = Pulses()
    sitl, link = _board(program, flash, trace)
    with sitl, link:
        assert link.handshake().servo == pm.Servo.ON
        sitl.advance(30)
        assert all(trace.pulses)  # from the very first tick, at the stored home: a parked robot does not move
        assert np.allclose(np.array([r[5] for r in trace.rows]), home, atol=1e-6)
        link.request(params_message(RATE, home + 0.5))  # not saved
        sitl.advance(3)
    trace = Pulses()
    sitl, link = _board(program, flash, trace)
    with sitl, link:
        link.handshake()
        sitl.advance(10)
        assert all(trace.pulses)
        assert np.allclose(trace.rows[-1][5], home, atol=1e-6)  # the stored home, not the unsaved one


def test_booting_into_hold_holds_the_stored_home(program, tmp_path):
    """hold at power-on holds the pose the servos start at (it used to command 0 mm: a jump at full speed)."""
    flash = tmp_path / "flash.bin"
    sitl, link = _board(program, flash)
    with sitl, link:
        link.handshake()
        home = sitl.robot.home_cables()
        link.request(params_message(RATE, home, boot_mode="hold", save=True))
        sitl.advance(3)
    trace = Pulses()
    sitl, link = _board(program, flash, trace)
    with sitl, link:
        assert link.handshake().mode == pm.Mode.HOLD
        sitl.advance(30)
        assert np.allclose(np.array([r[5] for r in trace.rows]), home, atol=1e-6)


def test_idle_ramps_to_a_new_home_and_back_from_another_mode(program):
    sitl, link = _board(program)
    with sitl, link:
        link.handshake()
        home = sitl.robot.home_cables()
        link.request(params_message(RATE, home))
        sitl.advance(5)
        start = sitl.tick
        target = home + np.array([3.0, -2.0, 0.0])
        link.request(params_message(RATE, target))
        sitl.advance(200)
        frames = [t for t in link.telemetry_through(sitl.tick) if t.tick >= start]
        cmd = _commands_nm(frames)
        assert np.abs(np.diff(cmd, axis=0)).max() == RAMP_NM_PER_TICK  # 2 mm/s, not a jump
        ramping = [t for t in frames if t.servo == pm.Servo.RAMP]
        assert abs(len(ramping) - 150) <= 2  # 3 mm at 20 um a tick
        assert frames[-1].servo == pm.Servo.ON
        assert np.array_equal(cmd[-1], np.round(target * 1e6).astype(np.int64))

        # a lower speed limit bounds the ramp too
        start = sitl.tick
        link.request(params_message(RATE, home, max_speed_mm_s=1.0))
        sitl.advance(350)
        cmd = _commands_nm([t for t in link.telemetry_through(sitl.tick) if t.tick >= start])
        assert np.abs(np.diff(cmd, axis=0)).max() == 1_000_000 // RATE
        assert np.array_equal(cmd[-1], np.round(home * 1e6).astype(np.int64))

        # a collection leaves cable 1 two millimetres out; idle brings it home at the ramp speed
        link.request(params_message(RATE, home))  # the default speed limit again (20 mm/s)
        away = np.round((home + np.outer(np.linspace(0, 2.0, 40), [1.0, 0.0, 0.0])) * 1e6).astype("<i4")
        set_mode(link, "collect")
        for k in range(0, 40, 20):
            link.send(pm.Setpoints(first_tick=0, q_nm=away[k:k + 20].tobytes()))
        sitl.advance(80)  # past the deadline: hold at the last setpoint
        held = link.telemetry_through(sitl.tick)[-1]
        assert held.mode == pm.Mode.HOLD and np.array_equal(held.command_nm, away[-1])
        start = sitl.tick
        set_mode(link, "idle")
        sitl.advance(150)
        frames = [t for t in link.telemetry_through(sitl.tick) if t.tick >= start]
        cmd = _commands_nm(frames)
        assert np.abs(np.diff(cmd, axis=0)).max() <= RAMP_NM_PER_TICK
        assert np.array_equal(cmd[-1], np.round(home * 1e6).astype(np.int64)) and frames[-1].servo == pm.Servo.ON


def test_a_zero_speed_limit_is_refused(program):
    sitl, link = _board(program)
    with sitl, link:
        link.handshake()
        m = params_message(RATE, sitl.robot.home_cables())
        m.max_step_nm = 0  # the controller and idle's ramp could not move at all
        assert link.request(m, check=False) == pm.Status.BAD_VALUE
        assert link.handshake().servo == pm.Servo.OFF  # refused whole: still no home
