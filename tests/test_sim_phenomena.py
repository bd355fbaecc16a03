"""Paper Fig. 2 on the simulator: the phenomena that make a model-less recurrent predictor necessary, asserted as numbers."""

import numpy as np
import pytest

from host.sim import SimulatedRobot
from host.sim.sweep import PAPER_SPEEDS, QUASI_STATIC_SPEED, phenomena, run_sweep

from conftest import hold


@pytest.fixture(scope="module")
def sweep(default_config):
    runs = run_sweep(lambda: SimulatedRobot(default_config, seed=11))
    return runs, phenomena(runs)


def metric(metrics, speed, name):
    return metrics["speeds"][f"{speed:g}"][name]


def test_tension_rises_with_take_up(sweep):
    runs, metrics = sweep
    for speed in (QUASI_STATIC_SPEED, *PAPER_SPEEDS):
        assert metric(metrics, speed, "rise_slope_N_per_mm") > 2.0
        low, high = metric(metrics, speed, "tension_range_N")
        assert 10.0 < low < high < 65.0  # inside the paper's safe range
    run = runs[1.0]
    up = run.samples.tension[run.phase == "up1", 0]
    assert np.corrcoef(np.arange(len(up)), up)[0, 1] > 0.99


def test_slow_loading_and_unloading_differ_by_a_hysteresis_offset(sweep):
    _, metrics = sweep
    slow = metric(metrics, 1.0, "hysteresis_offset_N")
    static = metric(metrics, QUASI_STATIC_SPEED, "hysteresis_offset_N")
    assert slow > 1.0  # loading branch above unloading branch
    assert static > 1.0  # it is there without speed: directional, not viscous
    assert abs(slow - static) < 0.3 * static


def test_deviation_from_quasi_static_grows_with_speed(sweep):
    _, metrics = sweep
    dev = [metric(metrics, s, "deviation_from_quasi_static_rms_N") for s in PAPER_SPEEDS]
    assert dev[0] < dev[1] < dev[2]
    assert dev[2] > 3 * dev[0]


def test_overshoot_after_reversal_grows_with_speed(sweep):
    _, metrics = sweep
    over = [metric(metrics, s, "overshoot_after_reversal_N") for s in PAPER_SPEEDS]
    assert over[0] < over[1] < over[2]
    assert over[2] > 2.0


def test_fast_stop_overshoots_then_restitutes(sweep):
    runs, metrics = sweep
    stop = {s: metric(metrics, s, "overshoot_at_stop_N") for s in PAPER_SPEEDS}
    assert stop[10.0] > 1.0
    assert stop[10.0] > 2 * max(stop[1.0], stop[2.5])
    hold2 = runs[10.0].samples.tension[runs[10.0].phase == "hold2", 0]
    assert np.argmax(hold2) < len(hold2) // 4  # the peak comes first, then the tension relaxes


def test_held_cable_sticks_then_slips(sweep):
    runs, _ = sweep
    run = runs[QUASI_STATIC_SPEED]
    held = run.samples.tension_true[run.phase == "up1", 1]  # cable 2 does not move; the robot bends past it
    steps = np.abs(np.diff(held))
    assert held[-1] - held[0] > 3.0  # it picks up tension as the robot bends...
    assert np.mean(steps < 1e-9) > 0.5  # ...while stuck most of the time...
    assert steps.max() > 0.05  # ...in discrete slips


def test_servo_and_electronics_delay(default_config):
    robot = SimulatedRobot(default_config.with_overrides({"sensor.control_rate": (1000.0, "Hz")}), seed=2)
    hold(robot, 0.5)
    cmd = np.tile(robot.home_cables(), (200, 1))
    cmd[:, 0] += 1.0  # step of 1 mm at t = 0
    s = robot.step(cmd)
    moved = np.argmax(np.abs(s.cable[:, 0] - s.cable[0, 0]) > 1e-6)
    felt = np.argmax(s.tension[:, 0] - s.tension[0, 0] > 0.5)
    delay = default_config.si("servo.command_delay") * 1000
    frame = default_config.si("servo.frame_period") * 1000
    assert delay <= moved <= delay + frame + 1  # ms: command delay plus waiting for the next servo frame
    assert felt > moved  # servo travel time and the 12.8 ms filter come on top
    assert np.max(np.diff(s.cable[:, 0])) <= default_config.si("servo.no_load_speed") + 1e-9  # mm per ms


def test_a_tip_force_reuses_the_compiled_kernel():
    """A tip force given for one tick is a read-only broadcast: passed on as it was, Numba compiled the whole kernel a second time
    at the first push, which froze SITL's robot for a minute on a loaded machine."""
    import numpy as np

    from host.sim import SimulatedRobot
    from host.sim import kernel as K

    robot = SimulatedRobot(seed=1)
    robot.step(robot.home_cables()[None])
    compiled = len(K.run_block.signatures)
    robot.step(robot.home_cables()[None], tip_force=np.array([-1.5, 0.0, 0.0]))  # one tick, as SITL steps
    assert len(K.run_block.signatures) == compiled
