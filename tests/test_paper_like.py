"""The bench effects of the paper-like preset: each visible when switched on, absent when off, and the preset loads."""

import numpy as np
import pytest

from host.cli import main
from host.sim import SimulatedRobot, load_config
from host.sim import kernel as K
from host.sim.config import ConfigError

from conftest import hold

BENCH_OFF = {  # the preset's effects, all off, so each test can switch on just one
    "sensor.thermal_offset": (0.0, ""), "sensor.thermal_gain": (0.0, ""), "servo.jitter": (0.0, "mm"),
    "servo.zero_drift": (0.0, "mm"), "servo.play_variation": (0.0, ""), "tendons.creep_compliance": (0.0, "mm/N"),
    "tendons.friction_spread": (0.0, ""), "backbone.friction_spread": (0.0, ""),
}
FAST_WAVES = {"environment.slow_period_min": (2.0, "min"), "environment.slow_period_max": (20.0, "min")}


@pytest.fixture(scope="module")
def preset():
    return load_config("paper-like")


def only(preset, **on):
    """The preset with every bench effect off except those given as key=(value, unit), and minutes-long waves."""
    overrides = {**BENCH_OFF, **FAST_WAVES}
    overrides.update({k.replace("__", "."): v for k, v in on.items()})
    return preset.with_overrides(overrides)


def minute_means(x, rate_hz=100):
    return x[: len(x) // (60 * rate_hz) * 60 * rate_hz].reshape(-1, 60 * rate_hz, *x.shape[1:]).mean(axis=1)


def test_preset_loads_by_name_and_by_file_and_switches_every_effect_on(preset):
    from_file = load_config("host/sim/presets/paper_like.toml")
    assert from_file.as_document() == preset.as_document() == load_config("paper_like").as_document()
    for key in BENCH_OFF:
        assert preset.si(key) > 0, key
    assert main(["sim", "params", "--robot-config", "paper-like"]) == 0


def test_default_robot_is_the_robot_without_bench_effects(default_config, preset):
    doc = default_config.as_document()
    assert "thermal_offset" not in doc["sensor"] and "creep_compliance" not in doc["tendons"]  # old models still match
    assert "thermal_offset" in preset.as_document()["sensor"]
    robot = SimulatedRobot(default_config, seed=3)
    assert robot.P[K.P_BENCH] == 0 and robot.P[K.P_FRIC_SPREAD] == 0  # the kernel skips every bench effect
    assert np.all(robot.fric == 1) and np.all(robot.mhy_seg == default_config.si("backbone.hysteresis_moment"))


@pytest.mark.parametrize("text, fragment", [
    ('[sensor]\nthermal_gain = { value = 0.9, unit = "" }\n', "sensor.thermal_gain"),
    ('[tendons]\ncreep_compliance = { value = 0.01, unit = "mm" }\n', "tendons.creep_compliance"),
    ('[servo]\njitter = { value = -0.1, unit = "mm" }\n', "servo.jitter"),
    ('[environment]\nslow_period_min = { value = 4, unit = "hour" }\n', "environment.slow_period_min"),
    ('[tendons]\ncreep_time = { value = 1, unit = "ms" }\n', "tendons.creep_time"),
])
def test_bad_bench_parameters_are_rejected_naming_the_key(tmp_path, text, fragment):
    path = tmp_path / "robot.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=fragment.replace(".", r"\.")):
        load_config(path)


def test_unknown_preset_name_lists_the_presets():
    with pytest.raises(ConfigError, match="paper-like"):
        load_config("paper-unlike")


def gauge_error(cfg, seed=1, minutes=10):
    """Measured minus true tension at a constant pose, per tick: the gauge chain's own error."""
    robot = SimulatedRobot(cfg, seed=seed)
    s = hold(robot, minutes * 60)
    return s.tension - s.tension_true, s


def test_gauge_temperature_drift_moves_the_reading_at_a_constant_pose(preset, default_config):
    err, _ = gauge_error(only(preset, sensor__thermal_offset=(90.0, "")))
    span = np.ptp(minute_means(err), axis=0)
    assert np.all(span > 0.8)  # N over 10 min, on every gauge
    assert np.corrcoef(err.T)[np.triu_indices(3, 1)].max() < 0.9  # each gauge drifts its own way
    err0, _ = gauge_error(default_config)
    assert np.all(np.ptp(minute_means(err0), axis=0) < 0.4)  # default: the 0.16 N rms drift and noise only


def test_gauge_gain_drift_scales_with_tension(preset):
    cfg = only(preset, sensor__thermal_gain=(0.05, ""))
    err, s = gauge_error(cfg)
    assert np.ptp(minute_means(err)[:, 0]) > 0.2
    # the same robot with its cables eased to ~3 N of tension: the error shrinks with the tension
    robot = SimulatedRobot(cfg, seed=1)
    low = hold(robot, 600, robot.home_cables() - 2.6)
    assert low.tension_true.mean() < 0.3 * s.tension_true.mean()
    assert np.ptp(minute_means(low.tension - low.tension_true)[:, 0]) < 0.5 * np.ptp(minute_means(err)[:, 0])


def test_creep_grows_with_held_tension_and_partly_recovers(preset, default_config):
    cfg = only(preset, tendons__creep_compliance=(0.01, "mm/N"), tendons__creep_time=(2.0, "min"))
    robot = SimulatedRobot(cfg, seed=2)
    pulled = robot.home_cables() + [3.0, 3.0, 3.0]
    s = hold(robot, 600, pulled)
    high = robot.creep[0].copy()
    assert np.all(high > 0.8 * 0.01e-3 * s.tension_true[-1])  # m: near J * T after 5 creep times
    assert np.all(s.tension_true[-1] < s.tension_true[100] - 1.0)  # held tension falls as the cables creep
    hold(robot, 600, robot.home_cables() - 1.5)  # eased off: the recoverable part comes back, the set stays
    assert np.all(robot.creep[0] < 0.9 * high) and np.all(robot.creep[0] > 0.3 * high)
    assert np.all(robot.creep_set[0] > 0.3 * high)
    ref = SimulatedRobot(default_config, seed=2)
    s0 = hold(ref, 600, pulled)
    assert np.all(np.abs(s0.tension_true[-1] - s0.tension_true[100]) < 0.3) and np.all(ref.creep == 0)


def test_servo_zero_drift_and_jitter_move_a_held_cable(preset, default_config):
    s_zero = hold(SimulatedRobot(only(preset, servo__zero_drift=(0.2, "mm")), seed=4), 600)
    assert np.all(np.ptp(minute_means(s_zero.cable), axis=0) > 0.1)  # mm: the servo's zero wanders
    s_jit = hold(SimulatedRobot(only(preset, servo__jitter=(0.05, "mm")), seed=4), 60)
    assert np.all(s_jit.cable[100:].std(axis=0) > 0.01)
    s0 = hold(SimulatedRobot(default_config, seed=4), 60)
    assert np.all(s0.cable[100:].std(axis=0) == 0)


def test_servo_play_varies_slowly(preset):
    cfg = only(preset, servo__jitter=(0.05, "mm"), servo__play_variation=(1.0, ""))
    s = hold(SimulatedRobot(cfg, seed=5), 600)
    sd = minute_means(np.abs(np.diff(s.cable, axis=0)))  # how much the wheel jumps, minute by minute
    steady = hold(SimulatedRobot(only(preset, servo__jitter=(0.05, "mm")), seed=5), 600)
    sd0 = minute_means(np.abs(np.diff(steady.cable, axis=0)))
    assert np.all(sd.max(axis=0) > 3 * sd.min(axis=0))  # the jitter comes and goes with the play
    assert np.all(sd0.max(axis=0) < 1.5 * sd0.min(axis=0))  # without the variation it is steady


def test_friction_differs_from_run_to_run_but_not_across_a_power_cycle(preset, default_config):
    cfg = only(preset, tendons__friction_spread=(0.2, ""), backbone__friction_spread=(0.2, ""))
    draws = [SimulatedRobot(cfg, seed=seed) for seed in range(4)]
    assert len({tuple(np.round(r.fric, 9)) for r in draws}) == 4
    assert len({tuple(np.round(r.mhy_seg, 12)) for r in draws}) == 4
    assert all(np.all(SimulatedRobot(default_config, seed=seed).fric == 1) for seed in range(4))
    # the physics uses it: the same seed (same servo phase) with and without the spread feels different tensions
    sweep = np.linspace(0.0, 5.0, 1000)[:, None] * [1.0, 0.0, 0.0]
    a = SimulatedRobot(cfg, seed=0).step(draws[0].home_cables() + sweep)
    b = SimulatedRobot(only(preset), seed=0).step(draws[0].home_cables() + sweep)
    assert np.abs(a.tension_true - b.tension_true).max() > 0.2
    robot = draws[1]
    fric, waves = robot.fric.copy(), robot.waves.copy()
    robot.power_cycle(99)  # the same bench, switched off and on
    assert np.array_equal(robot.fric, fric) and np.array_equal(robot.waves, waves)
    robot.reset(99)  # another run
    assert not np.array_equal(robot.fric, fric)
