"""The C++ core built natively through PlatformIO, against the Python specification: bit for bit, and bad input refused."""

import json
import subprocess

import numpy as np
import pytest

from host.fixedpoint import spec as fx
from host.fixedpoint import replay as R
from host.fixedpoint import blob as wb
from host.cli import main as host_main
from host.cli.common import simulator_factory
from host.data.collect import collect
from host.fixedpoint.export import export
from host.firmware.pio import build
from host.data.recording import open_recording
from host.sim import load_config
from host.data.surface import TensionBand
from host.learn.train import TrainConfig, load_dataset, train
from tests.test_fixedpoint import bad_blobs

TICKS = 100_000  # 1000 s of recording at 100 Hz
COUNTS_PER_N, ZERO_COUNTS = 50.0, 200.0  # the simulator's nominal sensor calibration (robot.toml [sensor])


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    root = tmp_path_factory.mktemp("fw") / "rec"
    collect(root, simulator_factory(load_config()), TICKS / 100.0, TensionBand(5.0, 40.0), seed=3, progress=False)
    return root


@pytest.fixture(scope="module")
def lstm64(recording, tmp_path_factory):
    """The committed LSTM-64, calibrated on this recording."""
    out = tmp_path_factory.mktemp("w64")
    summary = export("models/lstm64.pt", out, str(recording))
    return out, summary


@pytest.fixture(scope="module")
def lstm32(recording, tmp_path_factory):
    """A small LSTM-32 trained here, as a user's `host train` would make it."""
    out = tmp_path_factory.mktemp("w32")
    data = load_dataset(recording)
    train(TrainConfig(hidden=32, epochs=4, batch=16, threads=1), data, out / "lstm32.pt", progress=False)
    summary = export(out / "lstm32.pt", out, str(recording))
    return out, summary


def _replay(recording, blob_path, ticks, samples_per_tick=200, compliant_every=500, tare=False, seed=1,
            model_divider=1, lambda_mN=None):
    rec = open_recording(recording)
    commands = rec.cable_array("command")[:ticks]
    counts = rec.cable_array("tension")[:ticks] * COUNTS_PER_N + ZERO_COUNTS
    q = wb.unpack(blob_path.read_bytes())
    span = rec.cable_array("command")  # limits from the whole recording: its first ticks may all rest at home
    control = dict(lambda_mN=q.lambda_mN if lambda_mN is None else np.asarray(lambda_mN, np.int64), gain_q16=fx.control_gain_q16(5.0, 100.0), max_step_nm=20_000,
                   q_min_nm=int(span.min() * 1e6) + 500_000, q_max_nm=int(span.max() * 1e6) - 500_000)
    compliant = (np.arange(ticks) % compliant_every) >= compliant_every * 4 // 5  # 20% of ticks, in windows
    tare_raw = None
    n = commands.shape[1]
    if tare:
        tare_raw = np.random.default_rng(seed + 1).normal(ZERO_COUNTS, 6, (1024, n)).round().astype(np.uint16)
    return R.Replay(np.round(commands * 1e6).astype(np.int64), R.raw_from_recording(counts, samples_per_tick, 6.0, seed),
                    fx.gain_q16([1000.0 / COUNTS_PER_N] * n), np.full(n, int(ZERO_COUNTS) << 16), control, compliant,
                    tare_raw, model_divider=model_divider), q


def _compare(program, blob, replay, model, tmp_path):
    replay.write(tmp_path / "in.bin")
    R.run_native(program, blob, tmp_path / "in.bin", tmp_path / "out.bin")
    native = R.read_output(tmp_path / "out.bin", replay.cables)
    reference = replay.reference(model)
    for name in R.OUTPUT_COLUMNS + R.OUTPUT_FLAGS:
        mismatch = np.argwhere(native[name] != reference[name])
        assert len(mismatch) == 0, f"{name} differs first at tick {mismatch[0][0]}: native " \
                                   f"{native[name][mismatch[0][0]]} vs reference {reference[name][mismatch[0][0]]}"
    return reference


def test_lstm64_pipeline_is_bit_exact_over_100k_ticks(recording, program, lstm64, tmp_path):
    out, _ = lstm64
    # a narrower deadband than the model's rest-safe one, so the law acts on both sides of it in this replay
    replay, q = _replay(recording, out / "weights.bin", TICKS, lambda_mN=[500, 500, 500])
    ref = _compare(program, out / "weights.bin", replay, q, tmp_path)
    # the run exercised every part: the controller moved, hit its rate limit and the travel limits, and the
    # model tracked the measured tension
    offset = ref["command_nm"] - replay.setpoints_nm
    assert np.abs(offset).max() > 1_000_000
    assert (np.abs(np.diff(offset, axis=0)) == replay.control["max_step_nm"]).sum() > 100
    assert np.isin(ref["command_nm"], [replay.control["q_min_nm"], replay.control["q_max_nm"]]).sum() > 10
    follow = ~replay.compliant
    follow[:1000] = False
    assert np.abs(ref["f_int_mN"] - ref["tension_mN"])[follow].mean() < 600  # mN: the model predicts
    assert 0.3 < (np.abs(ref["f_ext_mN"]) <= replay.control["lambda_mN"]).mean() < 0.95


def test_the_models_own_deadband_and_the_band_guard_are_bit_exact(recording, program, lstm64, tmp_path):
    """lambda 0 in the parameters: each tick's deadband comes from the model's calibrated head; a band narrowed
    around home makes the band guard act on both of its sides."""
    out, _ = lstm64
    q = wb.unpack((out / "weights.bin").read_bytes())
    assert q.adaptive, "the committed model carries an uncertainty deadband"
    arrays = q.arrays()
    arrays.update(band_lo_mN=np.full(3, 13_000), band_hi_mN=np.full(3, 17_000))
    narrowed = fx.QuantizedLSTM(q.hidden, q.cell_frac, q.head_frac, q.lambda_mN, q.model_id, q.model_rate_hz,
                                q.region_lo_nm, q.region_hi_nm, **arrays)
    blob = tmp_path / "narrow.bin"
    blob.write_bytes(wb.pack(narrowed))
    replay, _ = _replay(recording, blob, TICKS, lambda_mN=[0, 0, 0])
    ref = _compare(program, blob, replay, narrowed, tmp_path)
    lam = ref["lambda_mN"]
    # the deadband moved between the head's floor and ceiling, tick by tick
    assert np.all(lam >= q.lam_floor_mN) and np.all(lam <= q.lam_ceil_mN)
    assert all(len(np.unique(lam[:, k])) > 100 for k in range(3))
    assert np.all(lam.min(axis=0) < q.lam_ceil_mN // 2)
    # the guard: where a cable is measured above its band, a compliant tick never pulls it in, and below never lets
    # it out; and it was exercised on both sides
    compliant = replay.compliant
    step = ref["command_nm"][1:] - ref["command_nm"][:-1]
    tension = ref["tension_mN"][1:]
    on = compliant[1:, None]
    above, below = on & (tension > 17_000), on & (tension < 13_000)
    assert above.sum() > 100 and below.sum() > 100
    # a compliant tick's step comes from the controller alone only where the setpoint did not move
    still = np.all(replay.setpoints_nm[1:] == replay.setpoints_nm[:-1], axis=1)[:, None]
    assert not np.any(above & still & (step > 0)) and not np.any(below & still & (step < 0))
    assert ref["band_flag"][compliant].mean() > 0.05 and not ref["band_flag"][~compliant].any()


def test_lstm32_with_tare_and_1khz_sampling_is_bit_exact(recording, program, lstm32, tmp_path):
    """A 1 kHz loop: 20 samples per tick, the LSTM stepping every 10th tick (its 100 Hz training rate)."""
    out, _ = lstm32
    replay, q = _replay(recording, out / "weights.bin", 20_000, samples_per_tick=20, compliant_every=100, tare=True,
                        model_divider=10)
    ref = _compare(program, out / "weights.bin", replay, q, tmp_path)
    assert np.abs(ref["command_nm"] - replay.setpoints_nm).max() > 0


def test_fixed_point_adds_at_most_2_percent_to_the_float_error(lstm64, lstm32):
    for _, summary in (lstm64, lstm32):
        qr = summary["quantization"]
        assert qr["fixed_over_float"] <= 1.02, qr
        assert qr["points"] > 10_000


def test_exported_header_compiles_in(recording, lstm32, tmp_path):
    """`host train` then `host export-weights` gives a header the native build runs as its default weights."""
    out, summary = lstm32
    program = build("native", build_dir=tmp_path / "build",
                    defines={"TC_DEFAULT_WEIGHTS_HEADER": f'\\"{out / "default_weights.h"}\\"'})
    info = subprocess.run([str(program), "info"], capture_output=True, text=True, check=True).stdout
    assert summary["model_id"] in info and "LSTM-32" in info
    replay, q = _replay(recording, out / "weights.bin", 3000)
    _compare(program, "default", replay, q, tmp_path)


def test_the_committed_default_weights_are_a_valid_lstm64(program):
    info = subprocess.run([str(program), "info"], capture_output=True, text=True, check=True).stdout
    assert info.startswith("ok: LSTM-64")
    summary = json.loads(open("firmware/weights/weights.json").read())
    assert summary["model_id"] in info
    blob = subprocess.run([str(program), "check", "firmware/weights/weights.bin"], capture_output=True, text=True,
                          check=True).stdout
    assert blob == info  # the header and the blob beside it are the same bytes


def test_native_rejects_bad_blobs_with_one_line(program, lstm32, tmp_path):
    out, _ = lstm32
    good = (out / "weights.bin").read_bytes()
    for k, (bad, words) in enumerate(bad_blobs(good).items()):
        path = tmp_path / f"bad{k}.bin"
        path.write_bytes(bad)
        with pytest.raises(wb.BlobError):
            wb.check(bad)
        result = subprocess.run([str(program), "check", str(path)], capture_output=True, text=True)
        assert result.returncode != 0
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error:"), result.stderr
        assert any(w in lines[0] for w in words.split("|")), (words, lines[0])
    missing = subprocess.run([str(program), "replay", str(tmp_path / "none.bin"), "a", "b"], capture_output=True,
                             text=True)
    assert missing.returncode != 0 and "cannot open" in missing.stderr


def test_unsupported_models_are_refused_by_export(recording, tmp_path, capsys):
    data = load_dataset(recording)
    train(TrainConfig(hidden=8, seq=50, epochs=1, batch=8, threads=1), data, tmp_path / "lstm8.pt", progress=False)
    assert host_main(["export-weights", str(tmp_path / "lstm8.pt"), "--out", str(tmp_path / "w")]) != 0
    assert "runs LSTM-32/64" in capsys.readouterr().err
    train(TrainConfig(arch="gru", hidden=32, seq=50, epochs=1, batch=8, threads=1), data, tmp_path / "gru.pt",
          progress=False)
    assert host_main(["export-weights", str(tmp_path / "gru.pt"), "--out", str(tmp_path / "w")]) != 0
    assert "only LSTM models" in capsys.readouterr().err
    assert not (tmp_path / "w" / "weights.bin").exists()


def test_export_weights_cli_bad_input(tmp_path, capsys):
    assert host_main(["export-weights", str(tmp_path / "missing.pt"), "--out", str(tmp_path)]) != 0
    assert "does not exist" in capsys.readouterr().err
    (tmp_path / "junk.pt").write_bytes(b"not a model")
    assert host_main(["export-weights", str(tmp_path / "junk.pt"), "--out", str(tmp_path)]) != 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not a model file" in err
