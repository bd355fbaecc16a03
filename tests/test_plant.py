"""The simulated robot through the plant interface: determinism, streaming, limits, and loads inside the mechanics."""

import numpy as np
import pytest

from host.plant import Plane, Plant, PlantSamples, Tube
from host.sim import SimulatedRobot

from conftest import hold


def wander(robot, seconds=20.0, seed=0):
    rng = np.random.default_rng(seed)
    n = int(seconds * robot.rate_hz)
    steps = rng.normal(0.0, 0.05, (n, 3)).cumsum(axis=0)
    return robot.home_cables() + np.clip(steps, -3.0, 5.0)


def test_is_a_plant(robot):
    assert isinstance(robot, Plant)
    assert robot.rate_hz == 100.0
    info = robot.describe()
    assert info["plant"] == "simulator" and info["robot_config"]["servo"]["travel"]["unit"] == "mm"


def test_same_seed_same_output_and_block_size_does_not_matter(default_config):
    a, b, c = (SimulatedRobot(default_config, seed=5) for _ in range(3))
    cmd = wander(a)
    whole = a.step(cmd)
    np.testing.assert_array_equal(whole.tension, b.step(cmd).tension)
    parts = PlantSamples.concatenate([c.step(cmd[:777]), c.step(cmd[777:1500]), c.step(cmd[1500:])])
    np.testing.assert_array_equal(whole.tension, parts.tension)
    np.testing.assert_array_equal(whole.tension_true, parts.tension_true)
    np.testing.assert_allclose(parts.time, np.arange(1, len(cmd) + 1) / 100.0)


def test_different_seed_changes_the_noise(default_config):
    cmd = wander(SimulatedRobot(default_config, seed=0))
    x = SimulatedRobot(default_config, seed=1).step(cmd)
    y = SimulatedRobot(default_config, seed=2).step(cmd)
    assert not np.array_equal(x.tension, y.tension)
    assert np.max(np.abs(x.tension - y.tension)) < 2.0  # same robot, different noise and servo frame phase


def test_home_gives_the_home_tension(robot):
    s = hold(robot, 2.0)
    np.testing.assert_allclose(s.tension_true[-1], 15.0, atol=1e-6)
    np.testing.assert_allclose(s.tip[-1, :2], 0.0, atol=1e-9)


def test_slack_tension_is_zero_never_negative(robot):
    cmd = np.tile(robot.home_cables(), (300, 1))
    cmd[:, 2] = np.linspace(cmd[0, 2], 2.0, 300)  # release cable 3 far past taut
    s = robot.step(cmd)
    s2 = hold(robot, 1.0, cmd[-1])
    assert np.all(s.tension_true >= 0.0) and np.all(s2.tension_true >= 0.0)
    assert s2.tension_true[-1, 2] == 0.0


def test_backlash_is_lost_motion_when_slack(default_config):
    # the servo closes its loop on the output wheel, so backlash costs time, not position: after the gears
    # were dragged the other way, a pull first crosses the gap before the wheel moves
    first_move = {}
    for backlash in (0.0, 0.3):
        cfg = default_config.with_overrides({"servo.backlash": (backlash, "mm"), "sensor.control_rate": (1000.0, "Hz")})
        robot = SimulatedRobot(cfg, seed=0)
        slack = np.full(3, 8.0)  # every cable below the 12 mm taut position
        robot.step(np.linspace(robot.home_cables(), slack, 2000))
        rest = hold(robot, 0.5, slack).cable[-1, 0]
        s = hold(robot, 0.2, slack + np.array([1.0, 0.0, 0.0]))
        first_move[backlash] = int(np.argmax(s.cable[:, 0] > rest + 1e-9))
        assert s.tension_true[:, 0].max() == 0.0  # still slack: only the gears are in play
    lag_ms = first_move[0.3] - first_move[0.0]
    # 0.3 mm of play at the loop's 40 mm/s for a 1 mm error is 7.5 ms
    assert 5 <= lag_ms <= 12


def test_deadband_ignores_tiny_commands(robot):
    hold(robot, 0.5)
    before = robot.step(robot.home_cables()).cable[-1]
    nudged = robot.home_cables() + np.array([0.05, 0.0, 0.0])  # below half the 0.15 mm deadband
    after = hold(robot, 0.5, nudged).cable[-1]
    np.testing.assert_array_equal(before, after)


def test_servo_stalls_at_its_holding_torque(robot, default_config):
    cmd = np.tile(robot.home_cables(), (1000, 1))
    cmd[:, 0] = 60.0  # demand far more take-up than the cable can give
    s = robot.step(cmd)
    stall = default_config.si("servo.holding_torque") / default_config.si("servo.wheel_radius")
    assert s.tension_true[:, 0].max() == pytest.approx(stall, abs=1.0)
    assert s.cable[-1, 0] < 40.0  # it stopped well before the commanded position


def test_tip_force_acts_inside_the_mechanics(default_config):
    loaded = SimulatedRobot(default_config, seed=4)
    free = SimulatedRobot(default_config, seed=4)
    cmd = wander(loaded, 10.0, seed=3)
    force = np.zeros((len(cmd), 3))
    force[300:700, 1] = 1.5  # 1.5 N toward cable 1 (+y) for 4 s
    a = loaded.step(cmd, tip_force=force)
    b = free.step(cmd)
    # the internal part is exactly what the same commands give unloaded
    np.testing.assert_array_equal(a.tension_internal, b.tension_true)
    assert np.all(np.isfinite(a.tension))
    ext = a.tension_external[650]
    assert ext[0] < -1.0 and ext[1] > 0.5 and ext[2] > 0.5  # cable 1 slackens, 2 and 3 hold the load
    assert a.tip[650, 1] - b.tip[650, 1] > 1.0  # the tip gives way toward the force
    np.testing.assert_allclose(a.tension_external[:300], 0.0, atol=1e-12)
    # measured tension moves with the true tension: the gauge sees the load
    dmeas = a.tension[650] - b.tension[650]
    assert np.all(np.sign(dmeas) == np.sign(ext))


def test_pushing_down_on_the_tip_compresses_the_backbone(default_config):
    cfg = default_config.with_overrides({"tendons.static_friction": (0.0, ""), "tendons.kinetic_friction": (0.0, ""),
                                         "tendons.base_friction": (0.0, "N")})
    robot = SimulatedRobot(cfg, seed=0)
    hold(robot, 0.5)
    s = hold(robot, 1.0, tip_force=[0.0, 0.0, -5.0])
    assert np.all(s.tension_external[-1] < -0.5)  # axial load shortens the hose and relieves all tendons


def test_insertion_into_the_curved_tube_makes_contact_and_bends_the_robot(default_config):
    robot = SimulatedRobot(default_config, seed=0)
    tube = Tube.from_config(default_config)
    assert tube.inner_radius == pytest.approx(13.0) and tube.bend_radius == pytest.approx(63.0)
    robot.set_obstacles([tube])
    n = 300
    s = robot.step(np.tile(robot.home_cables(), (n, 1)), stage=np.linspace(0.0, 60.0, n))
    assert np.all(np.isfinite(s.tension)) and np.all(np.isfinite(s.tip))
    before = s.tip[:, 2] < tube.entry_z + tube.straight_length
    assert np.all(s.contact_force[before] == 0.0)
    assert s.contact_force[-1] > 1.0
    assert s.tip[-1, 0] > 3.0  # deflected toward the bend (+x)
    assert abs(s.tension_external[-1, 1]) > 1.0  # the gauges feel the wall


def test_plane_stops_the_tip(default_config):
    tips = {}
    for walled in (False, True):
        robot = SimulatedRobot(default_config, seed=0)
        if walled:  # free side x < 10 mm: a 10 mm disk touches it once its centre passes x = 0
            robot.set_obstacles([Plane(point=(10.0, 0.0, 0.0), normal=(-1.0, 0.0, 0.0))])
        target = robot.home_cables() + np.array([-2.0, -2.0, 6.0])  # bend toward +x
        robot.step(np.linspace(robot.home_cables(), target, 200))
        s = hold(robot, 2.0, target)
        tips[walled] = s.tip[-1, 0]
    assert tips[False] > 15.0
    assert tips[True] < 5.0  # a few mm of penalty penetration at most
    assert s.contact_force[-1] > 0.5


def test_bad_commands_are_rejected(robot):
    with pytest.raises(ValueError, match="shape"):
        robot.step(np.zeros((5, 2)))
    with pytest.raises(ValueError, match="finite"):
        robot.step(np.full((2, 3), np.nan))


def test_long_random_run_stays_bounded(default_config):
    robot = SimulatedRobot(default_config, seed=9)
    rng = np.random.default_rng(1)
    cmd = robot.home_cables() + rng.uniform(-4, 10, (6000, 3))  # abrupt random jumps every tick
    s = robot.step(cmd)
    assert np.all(np.isfinite(s.tension_true))
    assert s.tension_true.max() <= 64.0 and s.tension_true.min() >= 0.0
    assert np.all(np.linalg.norm(s.tip, axis=1) < 110.0)


def test_gravity_is_part_of_the_internal_tension(default_config):
    frictionless = {"tendons.static_friction": (0.0, ""), "tendons.kinetic_friction": (0.0, ""),
                    "tendons.base_friction": (0.0, "N"), "backbone.hysteresis_moment": (0.0, "N*mm")}
    tensions = {}
    for name, g, direction in (("none", 0.0, [0, 0, -1.0]), ("upright", 9.81, [0, 0, -1.0]), ("hanging", 9.81, [0, 0, 1.0])):
        cfg = default_config.with_overrides({**frictionless, "environment.gravity": (g, "m/s**2"),
                                             "environment.gravity_direction": (direction, "")})
        robot = SimulatedRobot(cfg, seed=0)
        target = robot.home_cables() + np.array([0.0, -1.0, 4.0])  # cable 3 pulls: bend toward +x
        robot.step(np.linspace(robot.home_cables(), target, 200))
        tensions[name] = hold(robot, 3.0, target).tension_internal[-1]
    up = tensions["upright"] - tensions["none"]
    down = tensions["hanging"] - tensions["none"]
    # upright, the weight of the bent robot pulls it further over, so cable 3, which holds the bend, needs less
    assert up[2] < -0.03
    assert down[2] > 0.03  # hanging, gravity straightens it instead
    assert np.max(np.abs(up)) < 1.0  # 23 g of robot: a small effect
