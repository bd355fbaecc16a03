"""The fixed-point specification on its own: primitives, tables, filter, deadband law, blob format, generated headers."""

import subprocess

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from host.firmware import codegen
from host.fixedpoint import spec as fx
from host.fixedpoint import blob as wb
from host.sim.sensor import lowpass

int64s = st.integers(-(1 << 40), 1 << 40)


@given(int64s, st.integers(1, 40))
def test_round_shift_is_round_half_up(v, s):
    expected = (v + (1 << (s - 1))) // (1 << s)  # Python ints: exact floor division
    assert int(fx.round_shift(v, s)) == expected
    assert abs(int(fx.round_shift(v, s)) * (1 << s) - v) <= 1 << (s - 1)


@given(st.integers(-(1 << 62), 1 << 62))
def test_saturation_edges(v):
    assert int(fx.sat16(v)) == min(max(v, -32768), 32767)
    assert int(fx.sat32(v)) == min(max(v, -(1 << 31)), (1 << 31) - 1)


@given(st.floats(1e-9, 1e6), st.integers(-(1 << 30), 1 << 30))
def test_requantize_follows_the_real_factor(real, v):
    mult, shift = fx.multiplier(real)
    assert (1 << 29) <= mult <= (1 << 30)
    got = int(fx.requantize(v, mult, shift))
    exact = v * real
    if abs(exact) < (1 << 31) - 2:
        assert abs(got - exact) <= 0.5 + abs(exact) * 2e-9 + 1e-9


def test_activation_tables_are_within_one_lsb_everywhere():
    z = np.arange(-32768, 32768)
    x = z / 2.0 ** fx.Z_FRAC
    ideal_sig = np.clip(np.round(32768 / (1 + np.exp(-x))), -32768, 32767)
    ideal_tanh = np.clip(32768 * np.tanh(x), -32768, 32767)
    assert np.abs(fx.sigmoid(z) - 32768 / (1 + np.exp(-x))).max() <= 1.0
    assert np.abs(fx.tanh(z) - ideal_tanh).max() <= 1.0
    assert np.abs(fx.sigmoid(z) - ideal_sig).max() <= 1
    # the symmetry makes the error antisymmetric: no drift for a cell fed symmetric inputs
    assert np.array_equal(fx.tanh(z[1:]), -fx.tanh(-z[1:]))
    assert np.array_equal(fx.sigmoid(z[1:]) + fx.sigmoid(-z[1:]), np.full(len(z) - 1, 32768))
    # the forget gate reaches 1 - 2^-15 only past pre-activation 11: a table ending at 8 would stop at 0.99966
    assert fx.sigmoid(int(10.5 * 2 ** fx.Z_FRAC)) > 32760
    c = np.arange(-(1 << 28), 1 << 28, 4099)
    assert np.abs(fx.tanh(c, 22) - np.clip(32768 * np.tanh(c / 2.0 ** 22), -32768, 32767)).max() <= 1.2


def test_firmware_segment_tables_give_the_specified_lookups_everywhere(program, tmp_path):
    """fixed.h's branch-free segment tables (the firmware's lookups) against lut(): every int16 gate input, and
    cell inputs at every cell format, around each segment edge and the table's end, and at the int32 limits."""
    rng = np.random.default_rng(3)
    edges = np.concatenate([np.int64(1) << np.arange(31), 3 * (np.int64(1) << np.arange(29))])
    cells = np.concatenate([edges + d for d in (-1, 0, 1)] + [rng.integers(-2**31, 2**31, 15_000),
                           (rng.standard_normal(15_000) * 2.0 ** rng.uniform(0, 30, 15_000)).astype(np.int64)])
    cells = np.concatenate([cells, -cells, [-2**31, 2**31 - 1, 0]])
    cells = np.clip(cells, -2**31, 2**31 - 1)
    (tmp_path / "in").write_bytes(cells.astype("<i4").tobytes())
    subprocess.run([str(program), "tables", str(tmp_path / "in"), str(tmp_path / "out")], check=True)
    got = np.frombuffer((tmp_path / "out").read_bytes(), "<i4").astype(np.int64)
    z = np.arange(-2**15, 2**15)
    assert np.array_equal(got[:65536], fx.sigmoid(z)) and np.array_equal(got[65536:131072], fx.tanh(z))
    fracs = range(fx.CELL_FRAC_RANGE[0], fx.CELL_FRAC_RANGE[1] + 1)
    want = np.concatenate([fx.tanh(cells, frac) for frac in fracs])
    assert got.size == 131072 + want.size and np.array_equal(got[131072:], want)
    assert {-32767, 32767} <= set(got[131072:].tolist())  # the cells reached both ends of the table


def test_filter_matches_the_float_filter_without_bias():
    rng = np.random.default_rng(0)
    raw = np.clip(np.round(1500 + 300 * np.sin(np.arange(400_000) / 3000.0)[:, None] + rng.normal(0, 6, (400_000, 3))),
                  0, 4095).astype(np.int64)
    state = fx.filter_prime(raw[0])
    fixed = fx.filter_run(state, raw) / 65536.0
    floating = np.column_stack([lowpass(raw[:, k].astype(float), float(raw[0, k]), 255 / 256) for k in range(3)])
    err = fixed - floating
    assert np.abs(err).max() < 3e-3  # counts
    assert abs(err.mean()) < 5e-5  # a truncating filter sits ~2e-3 counts low
    # a constant input is reached to within the rounding dead zone (half a step of 2^-8 of the Q16 state, from
    # either side), and the time constant is 256 samples
    s = fx.filter_prime([0, 0, 0])
    out = fx.filter_run(s, np.full((5000, 3), 1000))
    assert np.all(np.abs(out[-1] - (1000 << 16)) <= 128)
    s = fx.filter_prime([2000, 2000, 2000])
    assert np.all(np.abs(fx.filter_run(s, np.full((5000, 3), 1000))[-1] - (1000 << 16)) <= 128)
    assert abs(np.argmax(out[:, 0] >= (1 - np.exp(-1)) * (1000 << 16)) + 1 - 256) <= 1


def test_filter_clamps_out_of_range_samples():
    s = fx.filter_prime([65535, 20000, 0])
    assert s.tolist() == [fx.ADC_MAX << 16, fx.ADC_MAX << 16, 0]
    out = fx.filter_run(s, np.array([[65535, 16383, -5]]))
    assert out[0, 0] == fx.ADC_MAX << 16 and out[0, 2] == 0


def test_calibration_and_tare():
    raw = np.array([[200, 210, 190]] * 1024)
    offset = fx.tare_offset(raw)
    assert offset.tolist() == [200 << 16, 210 << 16, 190 << 16]
    gain = fx.gain_q16([20.0, 20.0, 20.0])  # 50 counts per N
    assert fx.tension_mN(np.array([700 << 16, 210 << 16, 189 << 16]), offset, gain).tolist() == [10000, 0, -20]
    with pytest.raises(ValueError):
        fx.tare_offset(raw[:1000])


control = st.fixed_dictionaries({
    "lam": st.integers(0, 5000), "gain": st.integers(0, 1 << 24), "max_step": st.integers(0, 1 << 20),
    "lo": st.integers(-(1 << 26), 0), "span": st.integers(0, 1 << 27)})


@settings(max_examples=300)
@given(control, st.integers(-(1 << 31), (1 << 31) - 1), st.integers(-(1 << 27), 1 << 27),
       st.integers(-(1 << 27), 1 << 27))
def test_deadband_law(c, f_ext, setpoint, offset):
    lo, hi = c["lo"], c["lo"] + c["span"]
    new_offset, command = fx.deadband_step(np.array([offset]), np.array([setpoint]), np.array([f_ext]),
                                           np.array([c["lam"]]), c["gain"], c["max_step"], lo, hi)
    command, new_offset = int(command[0]), int(new_offset[0])
    assert lo <= command <= hi
    assert new_offset == command - setpoint
    before = min(max(setpoint + offset, lo), hi)
    e = min(max(f_ext, -fx.EXCESS_LIMIT_mN), fx.EXCESS_LIMIT_mN)
    if abs(e) <= c["lam"]:
        assert command == before  # inside the deadband nothing moves (beyond the travel clamp)
    else:
        want = -(e - np.sign(e) * c["lam"]) * c["gain"] / 65536.0
        want = min(max(want, -c["max_step"]), c["max_step"])
        expected = min(max(setpoint + offset + want, lo), hi)
        assert abs(command - expected) <= 0.5
        if e > 0:  # a pull on the cable lets it out, never in
            assert command <= max(setpoint + offset, lo)


def test_blob_round_trip_and_rejections():
    rng = np.random.default_rng(1)
    h = 32
    arrays = dict(in_offset_nm=[14_000_000] * 3, in_mult=[1 << 29] * 3, in_shift=[40] * 3,
                  w_ih=rng.integers(-32767, 32767, (4 * h, 3)), w_hh=rng.integers(-32767, 32767, (4 * h, h)),
                  lstm_frac=rng.integers(10, 16, 4 * h), lstm_bias=rng.integers(-(1 << 40), 1 << 40, 4 * h),
                  fc1_w=rng.integers(-32767, 32767, (32, h)), fc1_frac=[14] * 32, fc1_bias=[0] * 32,
                  fc2_w=rng.integers(-32767, 32767, (3, 32)), fc2_frac=[14] * 3, fc2_bias=[5] * 3,
                  out_offset_mN=[17000] * 3, out_mult=[1 << 29] * 3, out_shift=[33] * 3,
                  lam_w=rng.integers(-32767, 32767, (3, 32)), lam_shift=[18] * 3, lam_bias=[900 << 18] * 3,
                  lam_floor_mN=[300, 250, 350], lam_ceil_mN=[3000, 3100, 3200], band_lo_mN=[5000] * 3,
                  band_hi_mN=[40000] * 3)
    q = fx.QuantizedLSTM(h, 22, 12, [200, 210, 220], bytes(range(16)), **arrays)
    blob = wb.pack(q)
    assert len(blob) == wb.blob_bytes(h)
    back = wb.unpack(blob)
    for name in fx.QuantizedLSTM.FIELDS:
        assert np.array_equal(getattr(back, name).reshape(-1), np.asarray(arrays[name]).reshape(-1)), name
    assert (back.cell_frac, back.head_frac, back.model_id, back.lambda_mN.tolist()) == (22, 12, bytes(range(16)),
                                                                                         [200, 210, 220])
    for bad, words in bad_blobs(blob).items():
        with pytest.raises(wb.BlobError, match=words):
            wb.check(bad)
    with pytest.raises(ValueError, match="not supported"):
        fx.QuantizedLSTM(48, 22, 12, [0, 0, 0], bytes(16), **arrays)


def bad_blobs(blob: bytes) -> dict:
    """Damaged copies of a good blob, each with the words its rejection must contain (shared with the C++ test)."""
    import struct
    import zlib

    def resealed(b: bytearray) -> bytes:
        return bytes(b[:-4]) + struct.pack("<I", zlib.crc32(bytes(b[:-4])))

    flipped = bytearray(blob)
    flipped[5000] ^= 0x10
    version = bytearray(blob)
    version[4] = 9
    shape = bytearray(blob)
    shape[8] = 48
    magic = bytearray(blob)
    magic[0:4] = b"XXXX"
    hidden = struct.unpack_from("<H", blob, 8)[0]
    at = {name: offset for name, _, _, offset in wb.layout(hidden)}
    floor_above_ceiling = bytearray(blob)  # cable 1's deadband floor above its ceiling
    struct.pack_into("<i", floor_above_ceiling, at["lam_floor_mN"], 1 << 30)
    band_inverted = bytearray(blob)  # cable 3's tension band upside down
    struct.pack_into("<i", band_inverted, at["band_lo_mN"] + 8, 1 << 30)
    return {blob[:-100]: "length|needs|too short", bytes(flipped): "CRC", resealed(version): "version",
            resealed(shape): "shape", bytes(magic): "magic", blob[:40]: "too short",
            resealed(floor_above_ceiling): "deadband", resealed(band_inverted): "band"}


def test_generated_headers_are_up_to_date():
    for path, text in codegen.files().items():
        assert path.exists(), f"{path} missing: run python -m host.firmware.codegen"
        assert path.read_text() == text, f"{path} is stale: run python -m host.firmware.codegen"
