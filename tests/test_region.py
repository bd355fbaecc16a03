"""The out-of-distribution guard: the controller stays in the model's training region, in the spec, native, SITL."""

import subprocess
import struct
import zlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from host.fixedpoint import spec as fx
from host.protocol import messages as pm
from host.data import region as R
from host.fixedpoint import blob as wb
from host.cli import main as host_main
from host.cli.common import simulator_factory
from host.data.collect import collect
from host.protocol.commands import board_region, fault_names, outside_region, params_message, set_mode, upload_weights
from host.firmware.pio import ROOT
from host.protocol.link import Link
from host.data.recording import open_recording
from host.sim import SimulatedRobot, load_config
from host.firmware.sitl import Sitl, Trace
from host.data.surface import TensionBand
from tests.test_firmware import _compare, _replay

DEFAULT_BLOB = ROOT / "firmware" / "weights" / "weights.bin"
HOME_MM = SimulatedRobot(load_config()).home_cables()


def with_region(blob: bytes, lo_nm, hi_nm) -> bytes:
    """The same model with another region (None: unbounded)."""
    q = wb.unpack(blob)
    unbounded = R.bounds_nm(None)
    q.region_lo_nm = np.asarray(unbounded[0] if lo_nm is None else lo_nm, np.int64)
    q.region_hi_nm = np.asarray(unbounded[1] if hi_nm is None else hi_nm, np.int64)
    return wb.pack(q)


def box_around(pose_mm, half_mm: float):
    """Bounds of a region whose every face lies half_mm from the pose's projection."""
    proj = R.DIRECTIONS @ np.round(np.asarray(pose_mm) * 1e6).astype(np.int64)
    return proj - int(half_mm * 1e6), proj + int(half_mm * 1e6)


def v2_blob(blob: bytes) -> bytes:
    """The version-2 layout of a version-3 blob: a 64-byte header without the region, as earlier builds wrote."""
    head = bytearray(blob[:64])
    struct.pack_into("<HH", head, 4, 2, 64)
    body = bytes(head) + blob[wb.HEADER_BYTES:-4]
    return body + struct.pack("<I", zlib.crc32(body))


# --------------------------------------------------------------------------- the specification
regions = st.lists(st.tuples(st.integers(-(1 << 27), 1 << 27), st.integers(0, 1 << 26)), min_size=R.FACES,
                   max_size=R.FACES)
poses = st.lists(st.integers(-(1 << 28), 1 << 28), min_size=3, max_size=3)


@settings(max_examples=300)
@given(regions, poses, st.lists(poses, min_size=1, max_size=20))
def test_the_guard_never_takes_a_pose_further_out(faces, start, targets):
    """From anywhere, a run of guarded moves never increases the violation: inside stays inside, outside can only
    come back; each cable either takes its candidate or holds, and a refusal is flagged."""
    lo = np.array([a for a, _ in faces], np.int64)
    hi = lo + np.array([w for _, w in faces], np.int64)
    pose = np.array(start, np.int64)
    for target in targets:
        before = fx.region_violation(pose, lo, hi)
        command, refused = fx.region_guard(pose, target, lo, hi)
        after = fx.region_violation(command, lo, hi)
        assert after <= before
        assert all(c in (p, t) for c, p, t in zip(command, pose, target))
        assert refused == any(c != t for c, t in zip(command, target))
        if before == 0 and fx.region_violation(np.array(target), lo, hi) == 0 and all(
                fx.region_violation(np.where(np.arange(3) == k, target, pose), lo, hi) == 0 for k in range(3)):
            assert list(command) == list(target)  # inside, a move that stays inside is not refused
        pose = command


def test_the_guard_stops_at_a_face_and_lets_a_pose_back():
    lo, hi = box_around([14.0, 14.0, 14.0], 1.0)
    inside = np.array([14_000_000] * 3)
    out, refused = fx.region_guard(inside, inside + [2_000_000, 0, 0], lo, hi)
    assert refused and list(out) == list(inside)  # cable 1 alone 2 mm out: held
    out, refused = fx.region_guard(inside, inside + [500_000, 0, 0], lo, hi)
    assert not refused and list(out) == [14_500_000, 14_000_000, 14_000_000]
    outside = inside + [3_000_000, 0, 0]
    # 2 mm out along cable 1, cable 1 - cable 2, cable 3 - cable 1 and the common take-up: the sum of the four
    assert fx.region_violation(outside, lo, hi) == 4 * 2_000_000
    out, refused = fx.region_guard(outside, outside + [-100_000, 0, 0], lo, hi)
    assert not refused and list(out) == [16_900_000, 14_000_000, 14_000_000]  # back toward the region: allowed
    out, refused = fx.region_guard(outside, outside + [100_000, 0, 0], lo, hi)
    assert refused and list(out) == list(outside)  # further out: held
    assert R.describe_outside({"directions": R.DIRECTIONS.tolist(), "lo_nm": lo.tolist(), "hi_nm": hi.tolist()},
                              outside / 1e6) is not None
    assert fault_names(pm.Fault.REGION | pm.Fault.SLACK) == "slack,region" and fault_names(0) == "-"  # host monitor


# --------------------------------------------------------------------------- the native build against it
@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    root = tmp_path_factory.mktemp("region") / "rec"
    collect(root, simulator_factory(load_config()), 300.0, TensionBand(5.0, 40.0), seed=4, progress=False)
    return root


def test_native_guard_is_bit_exact_with_a_region_that_acts_often(recording, program, tmp_path):
    commands = open_recording(recording).cable_array("command")
    full = R.from_commands(commands)
    lo, hi = R.bounds_nm(full)
    shrink = (hi - lo) // 4  # the middle half of every face: much of the recording lies outside
    blob_path = tmp_path / "tight.bin"
    blob_path.write_bytes(with_region(DEFAULT_BLOB.read_bytes(), lo + shrink, hi - shrink))
    replay, q = _replay(recording, blob_path, 30_000, compliant_every=300)
    ref = _compare(program, blob_path, replay, q, tmp_path)
    flags = ref["region_flag"].astype(bool)
    assert not flags[~replay.compliant].any()
    assert flags.sum() > 0.1 * replay.compliant.sum(), flags.sum()  # the guard acted on many compliant ticks
    # within each compliant stretch the pose never went further out than it started, tick by tick
    violation = fx.region_violation(ref["command_nm"], q.region_lo_nm, q.region_hi_nm)
    prev = fx.region_violation(np.vstack([ref["command_nm"][:1], ref["command_nm"][:-1]]), q.region_lo_nm,
                               q.region_hi_nm)
    assert np.all(violation[replay.compliant] <= prev[replay.compliant])
    assert (violation[replay.compliant] == 0).any() and (violation[replay.compliant] > 0).any()


# --------------------------------------------------------------------------- SITL: a push against the boundary
class Push(Trace):
    """A constant sideways tip force from tick `start` on: the controller walks the cables to relieve it."""

    start = 10 ** 9

    def inputs(self, tick):
        return None, (np.array([-3.0, 1.0, 0.0]) if tick >= self.start else None)


def _pushed_run(program, blob: bytes, ticks: int = 500, home=None):
    trace = Push()
    with Sitl(program, seed=8, paced=True, scenario=trace) as sitl, Link(sitl.port) as link:
        sitl.attach(link)
        link.handshake()
        upload_weights(link, blob)
        region = board_region(link.hello)  # as the board reports it after the upload
        link.request(params_message(100, HOME_MM if home is None else home))
        sitl.advance(3)
        # what `host run compliant` checks before it starts: the pose compliant mode takes as its setpoint
        warning = outside_region(link.hello, np.array(link.snapshot()[-1].command_nm) / 1e6, "the compliant setpoint")
        start = sitl.tick
        trace.start = start + 50  # compliant mode settles first
        set_mode(link, "compliant")
        sitl.advance(ticks)
        tel = [t for t in link.telemetry_through(sitl.tick) if t.tick > start + 1]
    return tel, warning, region


def test_compliant_mode_stops_at_the_region_and_flags_it(program):
    lo, hi = box_around(HOME_MM, 0.6)
    bounded, warning, region = _pushed_run(program, with_region(DEFAULT_BLOB.read_bytes(), lo, hi))
    free, _, no_region = _pushed_run(program, with_region(DEFAULT_BLOB.read_bytes(), None, None))
    assert warning is None  # home is inside: no warning
    assert region["lo_nm"] == lo.tolist() and region["hi_nm"] == hi.tolist() and no_region is None  # hello_reply
    for tel in (bounded, free):
        assert all(t.mode == pm.Mode.COMPLIANT for t in tel)
    v_bounded = fx.region_violation(np.array([t.command_nm for t in bounded]), lo, hi)
    v_free = fx.region_violation(np.array([t.command_nm for t in free]), lo, hi)
    assert v_free.max() > 500_000, "the push never walked the unbounded controller out of the box"
    assert v_bounded.max() == 0  # the guarded one never left it
    assert any(t.faults & pm.Fault.REGION for t in bounded)
    assert not any(t.faults & pm.Fault.REGION for t in free)
    moved = np.abs(np.array([t.command_nm for t in bounded]) - np.round(HOME_MM * 1e6)).max()
    assert moved > 300_000  # it did comply, up to the boundary


def test_a_pose_outside_only_moves_back_and_the_host_warns(program):
    lo, hi = box_around(HOME_MM + [2.0, 0.0, 0.0], 0.6)  # home lies 1.4 mm below the region along cable 1
    tel, warning, _ = _pushed_run(program, with_region(DEFAULT_BLOB.read_bytes(), lo, hi))
    assert warning and "outside the model's training region" in warning and warning.count("\n") == 0
    v = fx.region_violation(np.array([t.command_nm for t in tel]), lo, hi)
    assert v[0] > 0 and np.all(np.diff(v) <= 0)
    assert all(t.mode == pm.Mode.COMPLIANT for t in tel)


# --------------------------------------------------------------------------- old blobs
def test_a_version_2_blob_is_refused_with_one_line(program, tmp_path, capsys):
    old = v2_blob(DEFAULT_BLOB.read_bytes())
    with pytest.raises(wb.BlobError, match="format version 2, this build reads version 4"):
        wb.check(old)
    path = tmp_path / "v2.bin"
    path.write_bytes(old)
    native = subprocess.run([str(program), "check", str(path)], capture_output=True, text=True)
    assert native.returncode != 0 and native.stderr.count("\n") == 1 and "version 2" in native.stderr
    assert host_main(["upload-weights", str(path), "--port", "sitl"]) != 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "version 2" in err


def test_export_carries_the_region_and_warns_without_one(tmp_path, capsys):
    rec = tmp_path / "rec"
    collect(rec, simulator_factory(load_config()), 60.0, TensionBand(5.0, 40.0), seed=5, progress=False)
    assert host_main(["export-weights", "models/lstm32.pt", "--out", str(tmp_path / "a"), "--no-eval"]) == 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no training region" in err
    assert wb.check((tmp_path / "a" / "weights.bin").read_bytes()).region() is None
    assert host_main(["export-weights", "models/lstm32.pt", "--out", str(tmp_path / "b"), "--no-eval",
                      "--region-from", str(rec)]) == 0
    assert capsys.readouterr().err == ""
    info = wb.check((tmp_path / "b" / "weights.bin").read_bytes())
    want = R.bounds_nm(R.from_commands(open_recording(rec).cable_array("command")))
    assert info.region_lo_nm == want[0].tolist() and info.region_hi_nm == want[1].tolist()
    assert host_main(["export-weights", "models/lstm32.pt", "--out", str(tmp_path / "c"),
                      "--region-from", str(tmp_path / "nothing")]) != 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "does not exist" in err
