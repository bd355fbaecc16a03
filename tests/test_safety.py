"""Safety states of the firmware, run in SITL against the simulator (paced, so each check names its tick):
over-tension releases within the tick and latches, a railed sensor faults within 10 ms, overruns count and
fault, a slack cable is reported (and taken up in compliant mode), and a latched fault leaves only on
clear_fault."""

from __future__ import annotations

from contextlib import contextmanager

import numpy as np
import pytest

from host.protocol import messages as pm
from host.protocol.commands import params_message, set_mode
from host.protocol.link import Link
from host.sim import SimulatedRobot, load_config
from host.firmware.sitl import Scenario, Sitl

GAIN_MN_PER_COUNT, ZERO_COUNTS = 20, 200  # the firmware's default calibration (the simulator's nominal amplifier)


def _counts_q4(tension_N) -> np.ndarray:
    counts = ZERO_COUNTS + np.asarray(tension_N, float) * 1000 / GAIN_MN_PER_COUNT
    return np.round(counts * 16).astype("<u2")


@contextmanager
def _paced(program, rate_hz: int, seed: int, mode: str, scenario=None, home=None, **params):
    """Paced SITL with a handshaken link, the host's parameters (plus `params`; home: the robot's by default) sent
    and `mode` entered."""
    with Sitl(program, rate_hz=rate_hz, seed=seed, paced=True, scenario=scenario) as sitl, Link(sitl.port) as link:
        sitl.attach(link)
        link.handshake()
        link.request(params_message(rate_hz, sitl.robot.home_cables() if home is None else home, **params))
        set_mode(link, mode)
        yield sitl, link


def test_over_tension_releases_in_the_same_tick_and_latches(program):
    with _paced(program, 100, 2, "compliant") as (sitl, link):
        home = sitl.robot.home_cables()
        sitl.advance(100)
        # the gauges read 70 N on cable 1 for 30 ticks: above the 65 N default limit once the filter catches up
        levels = np.tile(_counts_q4([20.0, 70.0, 20.0]), (30, 1))
        link.send(pm.Inject(first_tick=0, adc_q4=levels.tobytes()))
        sitl.advance(60)
        tel = link.telemetry_through(sitl.tick)
        over = [t for t in tel if max(t.tension_mN) > 65_000]
        assert over, "the injected tension never crossed the limit"
        first = over[0]  # the very tick the measurement crossed 65 N
        assert first.mode == pm.Mode.FAULT and first.faults & pm.Fault.OVER_TENSION
        assert np.array_equal(first.command_nm, np.round(home * 1e6).astype(int))  # released to home at once
        before = [t for t in tel if t.tick < first.tick]
        assert before[-1].mode == pm.Mode.COMPLIANT
        # latched: the tension is back to normal, the fault stays; modes are refused; parameters do not clear it
        assert tel[-1].mode == pm.Mode.FAULT and max(tel[-1].tension_mN) < 65_000
        assert link.request(pm.SetMode(mode=int(pm.Mode.COMPLIANT)), check=False) == pm.Status.BAD_STATE
        link.request(params_message(100, home))
        sitl.advance(20)
        assert link.telemetry_through(sitl.tick)[-1].mode == pm.Mode.FAULT
        link.request(pm.ClearFault())
        sitl.advance(5)
        last = link.telemetry_through(sitl.tick)[-1]
        assert last.mode == pm.Mode.IDLE and last.faults == 0


def test_a_railed_sensor_faults_within_10_ms(program):
    rate = 1000
    with _paced(program, rate, 3, "compliant") as (sitl, link):
        sitl.advance(200)
        # the inject is handed over in tick `sitl.tick`, after that tick's samples: the next tick reads railed
        first_railed = sitl.tick + 1
        railed = np.tile(np.array([16 * 4095, _counts_q4(20.0), _counts_q4(20.0)], "<u2"), (30, 1))
        link.send(pm.Inject(first_tick=0, adc_q4=railed.tobytes()))
        sitl.advance(40)
        tel = link.telemetry_through(sitl.tick)
        faulted = [t for t in tel if t.faults & pm.Fault.SENSOR]
        assert faulted and faulted[0].mode == pm.Mode.FAULT
        # telemetry's tick counts completed ticks: the fault came at the end of the 10th railed millisecond
        assert faulted[0].tick - first_railed <= 10 * rate // 1000
        assert all(not (t.faults & pm.Fault.SENSOR) for t in tel if t.tick <= first_railed)


def test_control_overruns_are_counted_and_fault_at_the_configured_count(program):
    class Overruns(Scenario):
        def overrun(self, tick):
            return tick in (120, 130, 140, 150)

    with _paced(program, 100, 4, "compliant", Overruns(), overrun_limit=3) as (sitl, link):
        sitl.advance(200 - sitl.tick)
        tel = {t.tick: t for t in link.telemetry_through(200)}
        # telemetry of tick k (sent after it, stamped k + 1) shows the overruns reported before it
        assert tel[121].overruns == 1 and tel[121].mode == pm.Mode.COMPLIANT
        assert tel[131].overruns == 2 and tel[131].mode == pm.Mode.COMPLIANT
        assert tel[141].overruns == 3 and tel[141].mode == pm.Mode.FAULT and tel[141].faults & pm.Fault.OVERRUN
        assert tel[199].mode == pm.Mode.FAULT
        link.request(pm.ClearFault())
        sitl.advance(3)
        last = link.telemetry_through(sitl.tick)[-1]
        assert last.mode == pm.Mode.IDLE and last.overruns == 0


def test_overruns_never_fault_with_a_limit_of_zero(program):
    class Overruns(Scenario):
        def overrun(self, tick):
            return tick >= 100 and tick % 5 == 0

    with _paced(program, 100, 4, "compliant", Overruns(), overrun_limit=0) as (sitl, link):
        sitl.advance(300 - sitl.tick)
        last = link.telemetry_through(300)[-1]
        assert last.overruns == 40 and last.mode == pm.Mode.COMPLIANT


def test_a_slack_cable_is_reported_within_50_ms_and_is_no_fault(program):
    rate = 100
    with _paced(program, rate, 5, "collect") as (sitl, link):
        home = sitl.robot.home_cables()
        # let cable 1 out from home to 4 mm of take-up in 1 s (it is taut from 12 mm), then stay there
        path = np.tile(home, (200, 1))
        path[:100, 0] = np.linspace(home[0], 4.0, 100)
        path[100:, 0] = 4.0
        for k in range(0, len(path), 20):
            link.send(pm.Setpoints(first_tick=0, q_nm=np.round(path[k:k + 20] * 1e6).astype("<i4").tobytes()))
            sitl.advance(19)
        tel = link.telemetry_through(sitl.tick)
        link.request(pm.ClearFault())
        sitl.advance(2)
        cleared = link.telemetry_through(sitl.tick)[-1]
        sitl.advance(8)  # still slack: 50 ms on it is reported again
        after = [t for t in link.telemetry_through(sitl.tick) if t.tick > cleared.tick]
    low = [t for t in tel if t.tension_mN[0] < 500]
    assert low, "the cable never went slack"
    assert all(not t.faults & pm.Fault.SLACK for t in tel if t.tick < low[0].tick)
    flagged = [t for t in tel if t.faults & pm.Fault.SLACK]
    assert flagged and flagged[0].tick - low[0].tick <= 50 * rate // 1000  # 50 ms of near-zero tension
    # the report stays until clear_fault, and it is the only one: no fault, no other flag
    assert all(t.faults == pm.Fault.SLACK for t in tel if t.tick >= flagged[0].tick)
    # no fault: the collection goes on (no release to home, no take-up): the cable stays where the host put it
    assert all(t.mode == pm.Mode.COLLECT for t in tel if t.tick > 10)
    assert [t.command_nm[0] for t in tel if t.tick >= flagged[0].tick + 60][-40:] == [4_000_000] * 40
    # clear_fault clears the report at once although the cable is still slack, and the collection still runs ...
    assert cleared.tension_mN[0] < 500 and cleared.faults == 0 and cleared.mode == pm.Mode.COLLECT
    # ... and the still-slack cable is reported afresh 50 ms later, not at once
    again = next(t for t in after if t.faults & pm.Fault.SLACK)
    assert 0 < again.tick - cleared.tick <= 50 * rate // 1000 and again.mode == pm.Mode.COLLECT


@pytest.mark.parametrize("slack_N", [0.5, 0.0])
def test_compliant_mode_takes_up_a_slack_cable(program, slack_N):
    rate = 100
    home = SimulatedRobot(load_config()).home_cables()
    home[0] = 4.0  # cable 1 let out to 4 mm of take-up: slack (it is taut from 12 mm)
    # a deadband wider than any F_ext here: the law holds still, so whatever moves the cable is the slack handling
    with _paced(program, rate, 5, "compliant", home=home, slack_N=slack_N, lambda_N=(50, 50, 50)) as (sitl, link):
        sitl.advance(200)
        tel = link.telemetry_through(200)
    tension = np.array([t.tension_mN[0] for t in tel]) / 1000
    command = np.array([t.command_nm[0] for t in tel]) / 1e6
    low = np.flatnonzero(tension < 0.5)
    assert low.size and low[0] < 50, "the cable never went slack"
    if slack_N:  # detected, reported, taken up at the rate limit (20 mm/s) until it carries tension again
        flagged = next(i for i, t in enumerate(tel) if t.faults & pm.Fault.SLACK)
        assert flagged - low[0] <= 50 * rate // 1000
        assert np.all(np.diff(command[flagged + 1:flagged + 10]) > 0.19)
        assert np.all(tension[-50:] > slack_N) and command[-1] > 8.0
        assert all(t.mode == pm.Mode.COMPLIANT for t in tel[10:])
    else:  # with the check off nothing takes it up
        assert not any(t.faults & pm.Fault.SLACK for t in tel)
        assert np.all(tension[-50:] < 0.5) and abs(command[-1] - 4.0) < 1.0
