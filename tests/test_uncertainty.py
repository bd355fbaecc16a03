"""The deadband that follows the model's uncertainty, the tension band, play inputs and the recipe's scaling."""

import numpy as np
import pytest
import torch

from host.cli import main
from host.cli.common import simulator_factory
from host.data.collect import collect
from host.data.surface import TensionBand
from host.fixedpoint import spec as fx
from host.learn import uncertainty as U
from host.learn.compare import ROWS, pi_row
from host.learn.hysteresis import play, play_features
from host.learn.train import DataError, TrainConfig, load_dataset, scaled_recipe, train
from host.sim import load_config

TINY = dict(arch="lstm", hidden=8, seq=50, epochs=3, batch=8)


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    from conftest import collected

    return collected(tmp_path_factory, "unc", 300.0, seed=4)


@pytest.fixture(scope="module")
def data(rec):
    return load_dataset(rec)


# --------------------------------------------------------------------------- calibration
def test_the_calibration_covers_what_it_states_and_no_wider_than_it_must():
    rng = np.random.default_rng(0)
    scale = rng.uniform(0.1, 2.0, (50_000, 3))
    magnitude = np.abs(rng.normal(0.0, scale))  # the error grows with the scale: an informative head
    cal = U.calibrate(scale, magnitude, 0.999)
    m, floor, ceiling = (np.asarray(cal[k]) for k in ("multiplier", "floor_N", "ceiling_N"))
    lam = np.clip(m * scale, floor, ceiling)
    covered = (magnitude <= lam).mean(axis=0)
    assert np.all(covered >= 0.999) and np.all(floor <= ceiling)
    assert np.all((magnitude <= np.clip(0.97 * m * scale, floor, ceiling)).mean(axis=0) < 0.999)  # the smallest m
    assert np.all(lam.mean(axis=0) < 0.8 * ceiling)  # where the head is sure, the deadband is narrower
    # an uninformative head gains nothing: its deadband is about the fixed one
    flat = U.calibrate(np.ones_like(scale), magnitude, 0.999)
    assert np.allclose(np.clip(np.asarray(flat["multiplier"]), flat["floor_N"], flat["ceiling_N"]),
                       flat["ceiling_N"], rtol=0.02)


def test_the_quantile_head_predicts_a_quantile():
    rng = np.random.default_rng(1)
    feats = rng.uniform(0.0, 1.0, (40_000, 4))
    spread = 0.2 + 2.0 * feats[:, :1]  # the error's size follows the first feature
    magnitude = np.abs(rng.normal(0.0, np.repeat(spread, 3, axis=1)))
    w, b = U.fit_head(feats, magnitude, quantile=0.9)
    s = feats @ w.T + b
    assert abs((magnitude <= s).mean() - 0.9) < 0.01
    assert np.all(w[:, 0] > 1.0) and np.all(np.abs(w[:, 1:]) < 0.3)  # it found the feature that matters


def test_a_trained_model_carries_a_calibrated_deadband_and_its_band(data, tmp_path):
    file = train(TrainConfig(**{**TINY, "hidden": 32}), data, tmp_path / "m", progress=False)  # a size the board runs
    d = file["deadband"]
    assert d["method"] == "uncertainty" and file["deadband_N"] == d["ceiling_N"]
    assert np.all(np.asarray(d["calibration"]["rest_coverage"]) >= 0.999 - 1e-9)
    assert file["tension_band_N"] == [[5.0, 40.0]] * 3
    # the quantized head runs in the specification: clamped to [floor, ceiling], in mN
    from host.fixedpoint.export import export

    summary = export(tmp_path / "m.pt", tmp_path / "w", None, evaluate=False)
    assert summary["tension_band_mN"] == [[5000, 40000]] * 3
    from host.fixedpoint import blob as wb

    q = wb.unpack((tmp_path / "w" / "weights.bin").read_bytes())
    commands = np.round(data.commands[:3000] * 1e6).astype(np.int64)
    state = q.zero_state(1)
    lams = []
    for t in range(len(commands)):
        state, _, lam = q.step_with_deadband(state, commands[None, t])
        lams.append(lam[0])
    lams = np.array(lams)
    assert np.all(lams >= q.lam_floor_mN) and np.all(lams <= q.lam_ceil_mN)


def test_host_deadband_sizes_a_model_again_on_its_own_recording_only(rec, tmp_path, capsys):
    other = tmp_path / "other"
    collect(other, simulator_factory(load_config()), 120.0, TensionBand(5.0, 40.0), seed=9, progress=False)
    assert main(["train", "--data", str(rec), "--out", str(tmp_path / "m"), "--hidden", "8", "--seq", "50",
                 "--epochs", "2", "--batch", "8", "--deadband", "rest", "--quiet"]) == 0
    assert torch.load(tmp_path / "m.pt", weights_only=False)["deadband"]["method"] == "rest"
    capsys.readouterr()
    assert main(["deadband", str(tmp_path / "m.pt"), "--data", str(other), "--out", str(tmp_path / "x")]) != 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not the recording" in err and not (tmp_path / "x.pt").exists()
    assert main(["deadband", str(tmp_path / "m.pt"), "--data", str(rec), "--independent", str(other),
                 "--out", str(tmp_path / "u")]) == 0
    out = capsys.readouterr().out
    assert "follows the model" in out and "rest ticks covered" in out
    d = torch.load(tmp_path / "u.pt", weights_only=False)["deadband"]
    assert d["method"] == "uncertainty" and len(d["independent"][0]["rest_coverage"]) == 3
    assert main(["deadband", str(tmp_path / "m.pt"), "--data", str(rec)]) != 0  # in place only with --overwrite
    assert "--overwrite" in capsys.readouterr().err


# --------------------------------------------------------------------------- the band guard
def test_the_band_guard_refuses_only_moves_further_out_of_the_band():
    lo, hi = np.full(3, 5_000), np.full(3, 40_000)
    previous = np.array([10_000_000, 10_000_000, 10_000_000])
    candidate = previous + np.array([1000, -1000, 1000])
    # cable 1 above the band: its pull-in is refused; cable 2 below: its let-out refused; cable 3 inside: kept
    out, outside = fx.band_guard(previous, candidate, [41_000, 4_000, 20_000], lo, hi)
    assert out.tolist() == [previous[0], previous[1], candidate[2]] and outside == 1
    # the relief is always kept: letting out a cable above the band, taking up one below
    out, outside = fx.band_guard(previous, previous + np.array([-1000, 1000, 0]), [41_000, 4_000, 20_000], lo, hi)
    assert out.tolist() == (previous + np.array([-1000, 1000, 0])).tolist() and outside == 1
    out, outside = fx.band_guard(previous, candidate, [20_000, 20_000, 20_000], lo, hi)
    assert out.tolist() == candidate.tolist() and outside == 0


# --------------------------------------------------------------------------- play inputs and the PI baseline
def test_the_play_operator_follows_only_past_its_width_and_restarts_at_power_on():
    q = np.array([0.0, 1.0, 0.5, 0.2, 0.2, 3.0, 3.0])
    runs = np.array([0, 0, 0, 0, 1, 1, 1])
    p = play(np.repeat(q[:, None], 3, axis=1), runs, 0.3)[:, 0]
    assert p.tolist() == pytest.approx([0.0, 0.7, 0.7, 0.5, 0.2, 2.7, 2.7])  # the run 1 restarts at p = q
    u = play_features(np.repeat(q[:, None], 3, axis=1), runs, (0.3, 1.0))
    assert u.shape == (7, 6) and np.all(np.abs(u) <= 1.0 + 1e-6)


def test_a_model_with_play_inputs_trains_evaluates_and_is_refused_by_the_firmware_export(rec, data, tmp_path, capsys):
    file = train(TrainConfig(**TINY, play_widths_mm=(0.2, 1.0)), data, tmp_path / "p", progress=False)
    assert file["norm"]["play_widths_mm"] == [0.2, 1.0]
    assert file["state_dict"]["rnn.weight_ih_l0"].shape[1] == 3 + 6
    assert np.isfinite(file["validation"]["streaming"]["mae_N"])
    assert main(["evaluate", str(tmp_path / "p.pt"), str(rec)]) == 0
    assert main(["export-weights", str(tmp_path / "p.pt"), "--out", str(tmp_path / "w")]) != 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "play-operator inputs" in err


def test_the_prandtl_ishlinskii_row_beats_the_memoryless_mean(data):
    row = next(r for r in ROWS if r.arch == "pi")
    line = pi_row(row, data)
    spread = float(np.abs(data.tension - data.tension.mean(0)).mean())  # predicting the mean
    assert line["parameters"] == 3 * (4 + 3 * 10) and line["mae_N"] < 0.5 * spread


# --------------------------------------------------------------------------- the recipe follows the recording
def test_the_recipe_follows_the_recordings_length(data):
    cfg = TrainConfig()
    scaled, text = scaled_recipe(cfg, data, epochs_given=False, ema_given=False)
    assert scaled.batch < 16 and scaled.epochs > 120 and 0.9 < scaled.ema < 0.999  # 5 minutes: fewer, longer
    assert "streams" in text and "epochs" in text
    kept, _ = scaled_recipe(TrainConfig(epochs=7, ema=0.5, batch=16), data, True, True, True)
    assert (kept.epochs, kept.ema, kept.batch) == (7, 0.5, 16)  # what the user gave stays
    short = load_dataset(data.identity["path"], min_seconds=0.0)
    short.train = [(0, 2000)]
    with pytest.raises(DataError, match="record at least"):
        scaled_recipe(cfg, short, False, False)
