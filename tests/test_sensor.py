"""The gauge chain: the 255/256 filter's time constant, exact sample-by-sample simulation, and the fast equivalent."""

import numpy as np
import pytest

from host.sim import SimulatedRobot
from host.sim.sensor import adc_code, filter_weight, lowpass, time_constant_samples

from conftest import hold


def test_filter_step_response_has_256_sample_time_constant():
    a = filter_weight(8)
    assert a == 255 / 256
    y = lowpass(np.ones(2000), 0.0, a)
    first = int(np.argmax(y >= 1 - np.exp(-1)))
    # y[n] = 1 - a^(n+1) crosses 1-1/e after 256 samples: 12.8 ms at 20 kHz
    assert first + 1 == 256
    assert (first + 1) / 20_000 == pytest.approx(0.0128)
    assert time_constant_samples(a) == pytest.approx(255.5, abs=0.01)


def test_adc_rounds_and_clamps():
    assert adc_code(10.49, 4095.0) == 10.0
    assert adc_code(10.5, 4095.0) == 11.0
    assert adc_code(-3.0, 4095.0) == 0.0
    assert adc_code(5000.0, 4095.0) == 4095.0


def quiet(default_config, **extra):
    overrides = {"sensor.noise": (0.0, ""), "sensor.drift": (0.0, ""), "sensor.control_rate": (2000.0, "Hz")}
    overrides.update(extra)
    return default_config.with_overrides(overrides)


def test_exact_mode_is_the_filter_applied_to_every_20khz_sample(default_config):
    # at 2 kHz there is one mechanics step per tick, so the true tension of every step is visible
    robot = SimulatedRobot(quiet(default_config), seed=1, sensor="exact")
    cmd = np.tile(robot.home_cables(), (400, 1))
    cmd[100:, 0] += 3.0  # a pull makes the tension change
    s = robot.step(cmd)
    x = robot.gain_true[0] * s.tension_true[:, 0] + robot.offset_true[0]
    codes = np.repeat([adc_code(v, 4095.0) for v in x], 10)  # ten 20 kHz samples per 0.5 ms step
    y0 = robot.gain_true[0] * 15.0 + robot.offset_true[0]
    reference = lowpass(codes, y0, 255 / 256)[9::10]
    np.testing.assert_array_equal(s.adc[:, 0], reference)


def test_fast_mode_matches_exact_mode_in_distribution(default_config):
    cfg = default_config.with_overrides({"sensor.drift": (0.0, "")})
    stats = {}
    for mode in ("fast", "exact"):
        robot = SimulatedRobot(cfg, seed=3, sensor=mode)
        s = hold(robot, 60.0)
        stats[mode] = (s.adc[:, 0].mean(), s.adc[:, 0].std())
    assert stats["fast"][0] == pytest.approx(stats["exact"][0], abs=0.05)  # counts
    assert stats["fast"][1] == pytest.approx(stats["exact"][1], rel=0.15)
    assert stats["exact"][1] > 0.1  # noise survives the filter, so the comparison means something


def test_fast_and_exact_share_the_deterministic_part(default_config):
    cfg = quiet(default_config, **{"sensor.control_rate": (100.0, "Hz")})
    out = {}
    for mode in ("fast", "exact"):
        robot = SimulatedRobot(cfg, seed=1, sensor=mode)
        cmd = np.tile(robot.home_cables(), (300, 1))
        cmd[50:, 1] += np.linspace(0, 4, 250)
        out[mode] = robot.step(cmd)
    np.testing.assert_array_equal(out["fast"].tension_true, out["exact"].tension_true)
    # without noise they differ by ADC rounding: at most half a count, plus fast mode's rounding-noise
    # stand-in (sd 0.013 counts after the filter)
    assert np.max(np.abs(out["fast"].adc - out["exact"].adc)) <= 0.6


def test_calibrated_reading_reflects_gain_and_offset_errors(default_config):
    robot = SimulatedRobot(quiet(default_config, **{"sensor.control_rate": (100.0, "Hz")}), seed=0)
    s = hold(robot, 1.0)
    expected = (15.0 * (1 + np.array([0.015, -0.02, 0.01])) * 50 + np.array([6.0, -4.0, 3.0])) / 50
    np.testing.assert_allclose(s.tension[-1], expected, atol=0.01)  # fast mode keeps ADC rounding as noise
