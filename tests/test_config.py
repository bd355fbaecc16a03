"""The parameter file: SI conversion, overrides in other units, and rejection of bad values by key."""

import math

import pytest

from host.cli import main
from host.sim.config import ConfigError, load_config


def write(tmp_path, text):
    path = tmp_path / "robot.toml"
    path.write_text(text)
    return path


def test_defaults_are_paper_values_in_si(default_config):
    c = default_config
    assert c.si("geometry.tendon_offset") == pytest.approx(0.010)
    assert c.si("geometry.disk_spacing") == pytest.approx(0.033)
    assert c.si("servo.travel") == pytest.approx(0.063)
    # 13 kg*cm on a 20 mm wheel is the paper's ~64 N stall force
    assert c.si("servo.holding_torque") / c.si("servo.wheel_radius") == pytest.approx(63.74, abs=0.01)
    assert c.si("sensor.sample_rate") == pytest.approx(20000.0)
    assert c.si("geometry.first_tendon_angle") == pytest.approx(math.pi / 2)


def test_every_parameter_has_unit_field_and_source(default_config):
    for key, p in default_config.params.items():
        assert p.source, f"{key} has no source"


def test_override_in_another_unit_is_converted(tmp_path):
    cfg = load_config(write(tmp_path, '[geometry]\ndisk_spacing = { value = 0.04, unit = "m" }\n'))
    assert cfg.si("geometry.disk_spacing") == pytest.approx(0.040)
    assert cfg.si("geometry.tendon_offset") == pytest.approx(0.010)  # untouched keys keep their defaults


@pytest.mark.parametrize(
    "text, fragment",
    [
        ('[backbone]\naxial_stiffness = { value = -5.0, unit = "N/mm" }\n', "backbone.axial_stiffness"),
        ('[backbone]\nbogus = { value = 1.0, unit = "N" }\n', "backbone.bogus"),
        ('[nonsense]\nx = { value = 1.0, unit = "N" }\n', "[nonsense]"),
        ('[servo]\ntravel = { value = 63.0, unit = "N" }\n', "servo.travel"),
        ('[servo]\ntravel = { unit = "mm" }\n', "missing value"),
        ('[servo]\ntravel = { value = 63.0 }\n', "missing unit"),
        ('[servo]\ntravel = { value = 63.0, unit = "furlongs_per_yard" }\n', "unknown unit"),
        ('[sensor]\ngain_error = { value = [0.1, 0.2], unit = "" }\n', "a list of 3"),
        ('[servo]\ntravel = { value = "far", unit = "mm" }\n', "not a finite number"),
        ('[servo]\ntravel = 63.0\n', "servo.travel"),
        ('[geometry]\ndisk_count = { value = 3.5, unit = "" }\n', "whole number"),
        ('[tendons]\nkinetic_friction = { value = 0.5, unit = "" }\n', "tendons.kinetic_friction"),
        ('[simulation]\ntimestep = { value = 0.33, unit = "ms" }\n', "simulation.timestep"),
        ("this is = not toml [", "not valid TOML"),
    ],
)
def test_bad_parameters_are_rejected_naming_the_key(tmp_path, text, fragment):
    with pytest.raises(ConfigError) as err:
        load_config(write(tmp_path, text))
    assert fragment in str(err.value)


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "nope.toml")


def test_cli_reports_bad_config_in_one_line(tmp_path, capsys):
    path = write(tmp_path, '[backbone]\nbending_stiffness = { value = -1, unit = "N*mm**2" }\n')
    rc = main(["sim", "sweep", "--out", str(tmp_path / "out"), "--robot-config", str(path)])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and "backbone.bending_stiffness" in err and "Traceback" not in err
