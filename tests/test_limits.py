"""The firmware's limits come from one place (messages.toml's [limits]), and the firmware enforces their bounds.

Both sides are generated from the table (tests/test_fixedpoint.py fails when a generated file is stale); here: the
generated constants carry the table's numbers, the files that used to repeat them no longer do, the running
firmware refuses set_params outside the bounds, and a command of 0 nm is a pose like any other.
"""

import re
from pathlib import Path

import numpy as np
import pytest

from host import limits
from host.firmware.sitl import Sitl, Trace
from host.protocol import messages as pm
from host.protocol import schema as ps
from host.protocol.commands import params_message, upload_weights
from host.protocol.link import Link

ROOT = Path(__file__).resolve().parents[1]


def test_the_generated_limits_carry_the_tables_numbers():
    table = ps.load().limits
    assert {"sample_rate_hz", "max_tension_mN", "travel_max_nm", "max_speed_nm_s", "ramp_speed_nm_s"} <= set(table)
    header = (ROOT / "firmware" / "lib" / "core" / "generated" / "limits.h").read_text()
    for name, limit in table.items():
        assert getattr(limits, name.upper()) == limit.value
        camel = "".join(part.capitalize() for part in name.split("_"))
        assert re.search(rf"\bk{camel} = {limit.value};", header), name


# the places that once wrote the limits out by hand (issue 23), in the firmware's units and the host's
FIRMWARE_FILES = ["firmware/lib/core/app.cpp", "firmware/lib/core/app.h", "firmware/lib/core/weights.cpp",
                  "firmware/src/native/sitl.cpp", "firmware/src/stm32/board_config.h", "firmware/src/stm32/bench.cpp"]
HOST_FILES = ["host/cli/common.py", "host/cli/bench.py", "host/cli/firmware.py", "host/protocol/commands.py",
              "host/board/serial_plant.py", "host/board/doctor.py", "host/firmware/sitl.py", "host/fixedpoint/blob.py",
              "host/experiments/rest.py", "host/firmware/fuzz.py", "host/firmware/budget.py"]


def _literals(text: str, values) -> list[str]:
    found = []
    for value in values:
        # the number written out, with or without digit separators, not as part of a longer number
        pattern = rf"(?<![\w.]){re.escape(str(value))}(?![\w.])|(?<![\w.]){re.escape(f'{value:_}')}(?![\w.])"
        found += [m.group(0) for m in re.finditer(pattern, text)]
    return found


def test_no_limit_is_written_out_where_it_used_to_be():
    table = ps.load().limits
    # the distinctive ones: small numbers (and 2 mm/s, 5 mm/s/N) are too common to scan for
    firmware_values = [table[n].value for n in ("sample_rate_hz", "max_tension_mN", "travel_max_nm", "max_speed_nm_s",
                                                "home_nm")]
    host_values = ["65.0", "(0.0, 60.0)", "14.5"]  # the host's N and mm forms of the safe tension, travel and home
    stray = {}
    for f in FIRMWARE_FILES:
        hits = _literals((ROOT / f).read_text(), firmware_values)
        if hits:
            stray[f] = hits
    for f in HOST_FILES:
        text = (ROOT / f).read_text()
        hits = _literals(text, firmware_values) + [v for v in host_values if re.search(rf"(?<![\w.]){re.escape(v)}(?![\w.])", text)]
        if hits:
            stray[f] = hits
    assert stray == {}, f"limits written out by hand: {stray}; take them from host/limits.py or tc::limits"


def test_the_scan_finds_a_limit_written_out():
    assert _literals("p.max_tension_mN = 65000;  // x", [65000]) == ["65000"]
    assert _literals("rate = 20_000", [20000]) == ["20_000"]
    assert _literals("x = 650000 + 0x20000000", [65000, 20000000]) == []


def _request(sitl_program, message) -> pm.Status:
    with Sitl(sitl_program, paced=True) as sitl, Link(sitl.port) as link:
        sitl.attach(link)
        link.handshake()
        return link.request(message, check=False)


@pytest.mark.parametrize("change, status", [
    ({}, pm.Status.OK),
    ({"max_tension_mN": limits.MAX_TENSION_MN}, pm.Status.OK),
    ({"max_tension_mN": limits.MAX_TENSION_MN + 1}, pm.Status.BAD_VALUE),  # above the ceiling
    ({"deadline_ticks": 0}, pm.Status.BAD_VALUE),
    ({"slack_mN": -1}, pm.Status.BAD_VALUE),
    ({"slack_mN": 0}, pm.Status.OK),  # never slack
    ({"slack_mN": limits.MAX_TENSION_MN}, pm.Status.BAD_VALUE),  # at the safe tension itself
], ids=["defaults", "at the ceiling", "above the ceiling", "no deadline", "negative slack", "slack off",
        "slack at the safe tension"])
def test_set_params_is_bounded_by_the_limits(program, change, status):
    message = params_message(100, np.full(3, limits.HOME_NM / 1e6))
    for field, value in change.items():
        setattr(message, field, value)
    assert _request(program, message) == status


def test_the_host_refuses_the_same_bounds_in_one_line():
    home = np.full(3, limits.HOME_NM / 1e6)
    for kwargs in ({"max_tension_N": limits.MAX_TENSION_MN / 1e3 + 1}, {"slack_N": -0.1}, {"deadline_s": 0.0},
                   {"slack_N": limits.MAX_TENSION_MN / 1e3}):
        with pytest.raises(ValueError) as err:
            params_message(100, home, **kwargs)
        assert len(str(err.value).splitlines()) == 1


def test_an_upload_in_the_middle_of_a_ramp_does_not_jump_when_a_cable_sits_at_0_nm(program):
    """0 nm is a legal command: activating a model resets the pipeline from the pose commanded last, whatever it is
    (it once took a cable at 0 nm for "no command yet" and jumped to the home pose)."""
    trace = Trace()
    blob = (ROOT / "models" / "lstm32-weights" / "weights.bin").read_bytes()
    with Sitl(program, paced=True, scenario=trace) as sitl, Link(sitl.port) as link:
        sitl.attach(link)
        link.handshake()
        link.request(params_message(100, (0.0, 50.0, 50.0)))  # the first home: the pulses start there
        sitl.advance(5)
        link.request(params_message(100, (0.0, 30.0, 30.0)))  # idle ramps cables 2 and 3 down at 2 mm/s
        sitl.advance(50)
        start = sitl.tick
        upload_weights(link, blob)  # allowed in idle, ramp or not
        sitl.advance(20)
    commands = np.array([r[5] for r in trace.rows])  # mm per tick
    assert np.all(commands[start:, 0] == 0.0)
    assert commands[-1, 1] > 30.5, "the ramp had ended before the activation: the test proves nothing"
    step = np.abs(np.diff(commands[start:], axis=0)).max()
    assert step <= limits.RAMP_SPEED_NM_S / 1e6 / 100 + 1e-6, f"a jump of {step:.3f} mm in one tick"
