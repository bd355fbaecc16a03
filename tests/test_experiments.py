"""The paper's experiments through the firmware in SITL, shortened: the numbers must show compliance working."""

import json

import pytest

from host import experiments as E
from host.firmware import build


@pytest.fixture(scope="module")
def program():
    return build("native")


def test_impulses_are_relieved_within_a_fraction_of_a_second(program, tmp_path):
    m = E.impulse(tmp_path / "impulse", program=program, impulses=4)
    assert m["compliant_fraction_left_at_0.2s"] < 0.5
    assert m["controller_off_fraction_left_at_0.2s"] > 0.8  # without the controller the block keeps pressing
    assert m["compliant_force_at_1s_N"] < 0.25 * m["controller_off_force_at_1s_N"]
    assert (tmp_path / "impulse.png").stat().st_size > 10_000
    assert json.loads((tmp_path / "impulse.json").read_text())["impulses"] == 4


def test_insertion_keeps_contact_forces_low(program, tmp_path):
    m = E.insertion(tmp_path / "insertion", program=program, cycles=2)
    off = m["controller_off"]
    assert m["max_contact_N"] < 0.5 * off["max_contact_N"]
    assert m["seconds_above_N"]["8"] < 0.25 * off["seconds_above_N"]["8"]
    assert (tmp_path / "insertion.png").exists()


def test_tip_calibration_recovers_a_consistent_alpha(program, tmp_path):
    m = E.tip_calibration(tmp_path / "tip", program=program, poses=1, directions=3)
    assert 0.3 < m["alpha"] < 1.0 and m["r2"] > 0.8
    assert m["median_direction_error_deg"] < 15


def test_paced_sitl_runs_are_deterministic(program, tmp_path):
    """Same seed, same script: the same run to the last bit, however busy the machine is."""
    a = E.impulse(tmp_path / "a", program=program, impulses=2)
    b = E.impulse(tmp_path / "b", program=program, impulses=2)
    assert a["runs"] == b["runs"]
    c = E.impulse(tmp_path / "c", program=program, impulses=2, seed=1)
    assert c["runs"]["compliant"]["mean_tip_force_N"] != a["runs"]["compliant"]["mean_tip_force_N"]
