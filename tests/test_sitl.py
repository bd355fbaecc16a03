"""The firmware application in software-in-the-loop, driven through pyserial as a board would be."""

import time
from pathlib import Path

import numpy as np
import pytest

from host.protocol import framing
from host.protocol import messages as pm
from host.protocol.commands import params_message, set_mode, upload_weights
from host.protocol.link import Link, LinkError
from host.firmware.sitl import Sitl, Trace


def _setpoints(rows_nm: np.ndarray) -> pm.Setpoints:
    return pm.Setpoints(first_tick=0, q_nm=np.asarray(rows_nm, "<i4").tobytes())


def test_handshake_reports_versions_and_the_model(program):
    with Sitl(program) as sitl, Link(sitl.port) as link:
        hello = link.handshake()
        assert hello.protocol_version == pm.PROTOCOL_VERSION and hello.schema_hash == pm.SCHEMA_HASH
        assert hello.hidden == 64 and hello.control_rate_hz == 100 and hello.sample_rate_hz == 20000
        info = open("firmware/weights/weights.json").read()
        assert bytes(hello.model_id).hex() in info


def test_collect_mode_follows_setpoints_and_holds_when_they_stop(program):
    trace = Trace()
    with Sitl(program, scenario=trace, wait_ms=300) as sitl, Link(sitl.port) as link:
        link.handshake()
        home = sitl.robot.home_cables()
        link.request(params_message(100, home, deadline_s=0.1))
        set_mode(link, "collect")
        ramp = (home[None, :] + np.linspace(0, 2.0, 100)[:, None] * np.array([1.0, -0.5, 0.0])) * 1e6
        for k in range(0, 100, 20):
            link.send(_setpoints(ramp[k:k + 20]))
        for _ in range(100):  # until the firmware has run out of setpoints and holds
            tel = link.wait_telemetry(50, timeout=20)
            if tel[-1].mode == pm.Mode.HOLD:
                break
        tel = link.snapshot()
        followed = [t for t in tel if t.mode == pm.Mode.COLLECT]
        assert len(followed) >= 100
        last = np.array(followed[-1].command_nm)
        assert np.allclose(last, ramp[-1], atol=1)
        # no more setpoints: after the deadline (0.1 s = 10 ticks) the firmware holds the last command
        held = [t for t in tel if t.mode == pm.Mode.HOLD]
        assert held and held[0].faults & pm.Fault.DEADLINE
        assert np.allclose(held[-1].command_nm, ramp[-1], atol=1)
        # the simulated servos really moved there (within their deadband)
        assert np.allclose(trace.rows[-1][8], ramp[-1] / 1e6, atol=0.2)


def test_compliant_mode_relieves_a_push_and_a_fault_latches(program):
    class Push(Trace):
        def inputs(self, tick):
            return None, (np.array([-1.5, 0.0, 0.0]) if 300 <= tick < 500 else None)

    trace = Push()
    # paced: the ticks run as the test grants them, so the push lands in compliant mode on any machine
    with Sitl(program, scenario=trace, paced=True) as sitl, Link(sitl.port) as link:
        sitl.attach(link)
        link.handshake()
        link.request(params_message(100, sitl.robot.home_cables()))  # a fresh board's servos wait for a home
        set_mode(link, "compliant")
        assert sitl.tick < 250  # the push comes later
        sitl.advance(700 - sitl.tick)
        cmds = np.array([r[5] for r in trace.rows])
        ticks = np.array([r[0] for r in trace.rows])
        before = cmds[(ticks > 250) & (ticks < 300)].mean(0)
        during = cmds[(ticks > 450) & (ticks < 500)].mean(0)
        assert np.abs(during - before).max() > 0.3  # mm: the controller let cables move under the push
        # over-tension: a limit below the working tension latches a fault within one tick, and set_mode is refused
        link.request(params_message(100, sitl.robot.home_cables(), max_tension_N=5.0))
        sitl.advance(2)
        tel = link.telemetry_through(sitl.tick)
        assert tel[-1].mode == pm.Mode.FAULT and tel[-1].faults & pm.Fault.OVER_TENSION
        assert link.request(pm.SetMode(mode=pm.Mode.COMPLIANT), check=False) == pm.Status.BAD_STATE
        link.request(params_message(100, sitl.robot.home_cables()))
        link.request(pm.ClearFault())
        sitl.advance(2)
        assert link.telemetry_through(sitl.tick)[-1].mode == pm.Mode.IDLE


def test_weight_upload_persists_and_the_robot_boots_compliant_without_a_pc(program, tmp_path):
    from host.fixedpoint.export import export

    export("models/lstm64-long.pt", tmp_path / "w", evaluate=False)
    blob = (tmp_path / "w" / "weights.bin").read_bytes()
    flash = tmp_path / "flash.bin"
    with Sitl(program, flash=flash) as sitl, Link(sitl.port) as link:
        before = link.handshake()
        # a damaged upload is refused at commit and the old model stays
        bad = bytearray(blob)
        bad[3000] ^= 1
        with pytest.raises(LinkError, match="bad_upload"):
            upload_weights(link, bytes(bad), check_first=False)
        assert link.handshake().model_id == before.model_id
        info = upload_weights(link, blob)
        link.request(params_message(100, sitl.robot.home_cables(), boot_mode="compliant", save=True))
        assert bytes(link.handshake().model_id) == info.model_id
    # power cycle: the stored weights and parameters come back, and it starts compliant on its own
    with Sitl(program, flash=flash) as sitl:
        trace = Trace()
        sitl.scenario = trace
        while sitl.tick < 50 and sitl.error is None:
            pass
        assert sitl.mode == pm.Mode.COMPLIANT
        with Link(sitl.port) as link:
            assert bytes(link.handshake().model_id) == info.model_id


def test_bad_frames_are_counted_and_do_not_stop_the_loop(program):
    with Sitl(program) as sitl, Link(sitl.port) as link:
        link.handshake()
        good = framing.encode(pm.Hello.ID, 1, b"")
        link.port.write(b"\x07\x99\x42\x00" + good[:-3] + b"\x00" + bytes(range(1, 200)) + b"\x00")
        for _ in range(100):  # free-running: the junk lands in whichever tick it reaches the firmware
            tel = link.wait_telemetry(20)
            if tel[-1].bad_frames >= 2:
                break
        assert tel[-1].bad_frames >= 2
        assert tel[-1].tick > tel[0].tick
        assert link.request(pm.SetMode(mode=9), check=False) == pm.Status.BAD_VALUE


def test_a_firmware_of_another_protocol_is_named(program, monkeypatch):
    with Sitl(program) as sitl, Link(sitl.port) as link:
        monkeypatch.setattr(pm, "SCHEMA_HASH", 0x12345678)
        with pytest.raises(LinkError, match=rf"protocol mismatch: firmware \d+\.\d+\.\d+ .* this host speaks "
                                            rf"{pm.PROTOCOL_VERSION} \(schema 12345678\)"):
            link.handshake()


def test_collect_through_the_firmware_records_a_run(program, tmp_path):
    from host.cli import main

    assert main(["collect", "--port", "sitl", "--out", str(tmp_path / "rec"), "--minutes", "0.5", "--quiet"]) == 0
    from host.data.recording import open_recording

    rec = open_recording(tmp_path / "rec")
    tension = rec.cable_array("tension")
    assert len(tension) == 3000
    assert 5.0 < tension.min() and tension.max() < 40.0  # the band held, through the firmware's own sensor chain
    assert rec.meta["plant"]["plant"] == "serial"


def test_cli_commands_bad_input_is_one_line(tmp_path, capsys):
    from host.cli import main

    cases = [
        (["run", "compliant", "--port", str(tmp_path / "nope")], "does not exist"),
        (["monitor", "--port", str(tmp_path / "nope")], "does not exist"),
        (["upload-weights", str(tmp_path / "none.bin"), "--port", "sitl"], "does not exist"),
        (["collect", "--port", str(tmp_path / "nope"), "--out", str(tmp_path / "r"), "--minutes", "1"], "does not exist"),
    ]
    for argv, words in cases:
        assert main(argv) != 0
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and words in err, (argv, err)
    junk = tmp_path / "junk.bin"
    junk.write_bytes(b"\x01" * 100)
    assert main(["upload-weights", str(junk), "--port", "sitl"]) != 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "weight blob" in err


def test_monitor_and_run_against_sitl(program, capsys):
    from host.cli import main

    assert main(["run", "compliant", "--port", "sitl", "--seconds", "1"]) == 0
    assert "compliant mode" in capsys.readouterr().out
    assert main(["monitor", "--port", "sitl", "--seconds", "0.5"]) == 0
    out = capsys.readouterr().out
    assert "LSTM-64" in out and "idle" in out


def test_injected_sensor_readings_replace_the_converter(program):
    """Hardware-in-the-loop: the host's ADC levels drive the firmware's whole sensor chain."""
    # paced: the injections land in known ticks whatever the machine's speed (free-running, a slow host could wait
    # for its frames after the injected stretch had already passed)
    with Sitl(program, paced=True) as sitl, Link(sitl.port) as link:
        sitl.attach(link)
        link.handshake()
        level = np.full((40, 3), [1200 * 16, 700 * 16, 450 * 16 + 8], "<u2")  # counts x 16; the last one dithered
        start = sitl.tick
        for _ in range(8):  # 320 ticks: long enough for the filter (12.8 ms) to settle
            link.send(pm.Inject(first_tick=0, adc_q4=level.tobytes()))
        sitl.advance(800)
        tel = [t for t in link.telemetry_through(sitl.tick) if t.tick > start]
        readings = np.array([t.tension_mN for t in tel])
        settled = readings[np.all(np.abs(readings - [20000, 10000, 5010]) <= 12, axis=1)]
        assert len(settled) > 100  # (counts - 200) x 20 mN: 20 N, 10 N and, from 450.5 counts, 5.01 N
        assert np.abs(readings[-1] - [20000, 10000, 5010]).max() > 1000  # and the converter is back afterwards


@pytest.mark.parametrize("what", ["another file", "a directory", "a missing folder"])
def test_a_flash_file_that_is_no_image_is_refused_and_never_overwritten(program, what, tmp_path, capsys):
    from host.cli import main

    weights = Path(__file__).resolve().parents[1] / "firmware" / "weights" / "weights.bin"
    target = {"another file": tmp_path / "copy.bin", "a directory": tmp_path / "dir",
              "a missing folder": tmp_path / "missing" / "dir" / "f.bin"}[what]
    if what == "another file":
        target.write_bytes(weights.read_bytes())
    elif what == "a directory":
        target.mkdir()
    before = sorted(p.name for p in tmp_path.rglob("*"))
    assert main(["sitl", "--flash", str(target), "--seconds", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--flash" in err, err
    assert sorted(p.name for p in tmp_path.rglob("*")) == before  # nothing written beside it, no .tmp
    if what == "another file":
        assert target.read_bytes() == weights.read_bytes()
    # a new file in a folder that exists is a new, erased flash, written whole
    fresh = tmp_path / "fresh.bin"
    assert main(["sitl", "--flash", str(fresh), "--seconds", "1"]) == 0
    assert fresh.stat().st_size == 128 * 1024


class _SlowHost(Link):
    """A host that falls behind: its reader stops for a while once frames flow, as on a loaded machine."""

    stalls = 3

    def _dispatch(self, frame):
        if frame.type == pm.Telemetry.ID and self.stalls and self.telemetry_received % 100 == 50:
            self.stalls -= 1
            time.sleep(0.6)  # longer than a free-running SITL waits for a reader before it drops a frame
        super()._dispatch(frame)


def test_paced_sitl_waits_for_a_slow_host_and_drops_no_frame(program):
    with Sitl(program, rate_hz=100, seed=2, paced=True) as sitl, _SlowHost(sitl.port) as link:
        sitl.attach(link)
        link.handshake()
        link.request(params_message(100, sitl.robot.home_cables()))
        set_mode(link, "idle")
        sitl.advance(600)
        frames = link.telemetry_through(sitl.tick)
    ticks = [t.tick for t in frames]
    assert ticks[-1] >= 600 and ticks == list(range(ticks[0], ticks[-1] + 1))  # every tick's frame, in order


def test_free_running_sitl_waits_for_a_host_that_lags_for_a_moment(program):
    # a loaded machine's reader falls behind by a fraction of a second: that is a slow host, not a gone one
    with Sitl(program, rate_hz=100, seed=2) as sitl, _SlowHost(sitl.port) as link:
        link.handshake()
        frames = link.wait_telemetry(400, timeout=30.0)
    ticks = [t.tick for t in frames]
    assert ticks == list(range(ticks[0], ticks[0] + 400))  # none dropped across the host's three stalls
