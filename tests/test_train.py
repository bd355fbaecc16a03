"""Training tension predictors: model files, determinism and resume, errors, bad input, ONNX parity, compare."""

import json

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

from host.cli import main
from host.cli.common import simulator_factory
from host.data.collect import collect
from host.learn.compare import run_compare
from host.learn.onnx import export, parity
from host.learn.models import build
from host.data.recording import FORMAT, SCHEMA, RecordingWriter, prepare_directory
from host.sim import SimulatedRobot, load_config
from host.data.surface import TensionBand
from host.learn.train import DEADBAND_FACTOR, WARMUP, DataError, TrainConfig, load_dataset, load_model, train

TINY = dict(arch="lstm", hidden=8, seq=50, epochs=3, batch=8)


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    root = tmp_path_factory.mktemp("train") / "rec"
    collect(root, simulator_factory(load_config()), 240.0, TensionBand(5.0, 40.0), seed=2, progress=False)
    return root


@pytest.fixture(scope="module")
def data(rec):
    return load_dataset(rec)


def test_split_and_normalisation(data):
    n = data.identity["rows"]
    assert n == 24_000
    assert len(np.unique(data.runs)) >= 2  # the coverage recipe power-cycles the robot: several runs
    assert data.train[0][0] == 0 and data.validation[-1][1] == n
    cut = data.validation[0][0]
    assert cut == pytest.approx(0.8 * n, abs=1) and cut - data.train[-1][1] in (0, 200)
    for a, b in data.train + data.validation:  # no range crosses a power cycle
        assert len(np.unique(data.runs[a:b])) == 1
    rows = np.concatenate([np.arange(a, b) for a, b in data.train])
    x, y = data.normalise()
    assert np.allclose(x[rows].mean(0), 0, atol=1e-4) and np.allclose(y[rows].std(0), 1, atol=1e-3)


def test_power_on_pieces_start_from_zero_state_and_are_scored_at_once(data):
    from host.learn.train import _streams

    x, y = data.normalise()
    rng = np.random.default_rng(0)
    s = _streams(data, x, y, batch=4, seq=50, rng=rng, warmup=50)
    run_starts = set(np.flatnonzero(np.concatenate([[True], np.diff(data.runs) != 0])).tolist())
    train_starts = [a for a, _ in data.train]
    power_ons = [a for a in train_starts if a in run_starts]
    assert len(power_ons) >= 2
    resets = np.argwhere(s.reset)
    assert len(resets) >= len(power_ons)
    scored_at_once = 0
    for j, chunk in resets:
        first = s.x[j, chunk * 50].numpy()
        at = np.flatnonzero(np.all(np.isclose(x[power_ons], first), axis=1))
        if len(at) and float(s.weight[j, chunk * 50, 0]) == 1.0:
            scored_at_once += 1
        elif not len(at):  # a mid-run piece: its warm-up is not scored
            assert float(s.weight[j, chunk * 50:chunk * 50 + 50].sum()) == 0.0
    assert scored_at_once >= len(power_ons) - 1
    total = sum(b - a for a, b in data.train)
    assert float(s.weight.sum()) <= total and float(s.weight.sum()) > 0.8 * total


def test_model_file_is_self_describing(data, tmp_path):
    file = train(TrainConfig(**TINY), data, tmp_path / "m", progress=False)
    saved = torch.load(tmp_path / "m.pt", weights_only=False)
    for key in ("norm", "config", "data", "validation", "deadband_N", "robot_config", "state_dict"):
        assert key in saved
    assert saved["data"]["sha256"] == data.identity["sha256"]
    v = file["validation"]
    assert v["streaming"]["mae_kg"] == pytest.approx(v["streaming"]["mae_N"] / 9.80665)
    # the default deadband follows the model: a calibrated head between a floor and the rest quantile
    d = file["deadband"]
    assert d["method"] == "uncertainty" and d["rest_points"] > 1000
    assert np.all(np.asarray(d["floor_N"]) <= np.asarray(d["ceiling_N"])) and file["deadband_N"] == d["ceiling_N"]
    assert np.all(np.asarray(d["calibration"]["rest_coverage"]) >= 0.998)
    assert file["tension_band_N"] == [[5.0, 40.0]] * 3  # the collector's band
    rest = train(TrainConfig(**TINY, deadband="rest"), data, tmp_path / "r", progress=False)
    q = rest["deadband"]["rest_error_quantiles_N"]
    assert rest["deadband"]["method"] == "rest"
    assert np.all(np.asarray(q["p99"]) <= np.asarray(rest["deadband_N"]))
    assert np.all(np.asarray(rest["deadband_N"]) <= np.asarray(rest["deadband"]["rest_error_max_N"]))
    assert file["region"] == data.region and file["region"]["points"] == data.identity["rows"]
    paper = train(TrainConfig(**TINY, deadband="paper"), data, tmp_path / "p", progress=False)
    assert paper["deadband_N"] == pytest.approx([DEADBAND_FACTOR * e
                                                 for e in paper["validation"]["streaming"]["mae_N_per_cable"]])
    assert not (tmp_path / "m.ckpt").exists()
    model, loaded = load_model(tmp_path / "m.pt")
    assert loaded["config"]["hidden"] == 8


# TINY trains too few updates (3 epochs of 48) for its weight average (EMA 0.999) to leave the initial weights: 4.4 N,
# the mean's error. This one learns in seconds: 10 epochs, no EMA, a larger step.
LEARNS = {**TINY, "epochs": 10, "ema": 0.0, "lr": 1e-2}


def test_training_learns_far_better_than_the_mean_and_is_deterministic(data, tmp_path):
    a = train(TrainConfig(**LEARNS), data, tmp_path / "a", progress=False)
    b = train(TrainConfig(**LEARNS), data, tmp_path / "b", progress=False)
    for k in a["state_dict"]:
        assert torch.equal(a["state_dict"][k], b["state_dict"][k])
    hist = [h["val_mae_N"] for h in a["history"]]
    assert hist[-1] < 0.7 * hist[0]  # 2.89 -> 1.62 N
    # scored here, not by the trainer: the saved model streamed from zero state over each validation stretch, in
    # its own normalisation, its first WARMUP ticks unscored; the baseline predicts the training rows' mean tension
    model, file = load_model(tmp_path / "a.pt")
    norm = file["norm"]
    train_rows = np.concatenate([np.arange(lo, hi) for lo, hi in data.train])
    mean = data.tension[train_rows].mean(0)
    errors, baseline = [], []
    for lo, hi in data.validation:
        x = (data.commands[lo:hi] - np.array(norm["command_mean"])) / np.array(norm["command_std"])
        with torch.no_grad():
            y = model(torch.from_numpy(x[None].astype(np.float32)))[0][0].numpy()
        pred = y * np.array(norm["tension_std"]) + np.array(norm["tension_mean"])
        errors.append(np.abs(pred - data.tension[lo:hi])[WARMUP:])
        baseline.append(np.abs(mean - data.tension[lo:hi])[WARMUP:])
    mae, mae_mean = np.concatenate(errors).mean(), np.concatenate(baseline).mean()
    assert mae == pytest.approx(a["validation"]["streaming"]["mae_N"], rel=1e-3)  # the trainer scores the same
    # measured: 0.75 N against the mean's 4.54 N (0.17x; training seeds 1-3: 0.68-0.95 N). An untrained or
    # barely trained model stays near the mean (TINY: 4.44 N).
    assert mae_mean > 2.0 and mae < 0.25 * mae_mean  # tensions span the 5-40 N band: the mean is far off


def test_resume_after_a_crash_matches_an_uninterrupted_run(data, tmp_path):
    cfg = TrainConfig(**{**TINY, "epochs": 4})
    whole = train(cfg, data, tmp_path / "whole", progress=False)

    class Crash(Exception):
        pass

    def crash(epoch, val, seconds):
        if epoch == 2:
            raise Crash

    with pytest.raises(Crash):
        train(cfg, data, tmp_path / "cut", progress=False, on_epoch=crash)
    assert (tmp_path / "cut.ckpt").exists()
    resumed = train(cfg, data, tmp_path / "cut", resume=True, progress=False)
    for k in whole["state_dict"]:
        assert torch.equal(whole["state_dict"][k], resumed["state_dict"][k])
    assert [h["epoch"] for h in resumed["history"]] == [1, 2, 3, 4]


def test_windowed_and_streaming_agree_for_finite_memory_models(data, tmp_path):
    file = train(TrainConfig(arch="window-mlp", hidden=64, seq=40, epochs=1, batch=8), data, tmp_path / "w",
                 progress=False)
    v = file["validation"]
    assert v["windowed"]["mae_N"] == pytest.approx(v["streaming_subsample"]["mae_N"], rel=1e-5)


def test_onnx_matches_pytorch(data, tmp_path):
    file = train(TrainConfig(**{**TINY, "epochs": 1}), data, tmp_path / "m", progress=False)
    model, file = load_model(tmp_path / "m.pt")
    path = export(model, file, tmp_path / "m.onnx")
    a, _ = data.validation[0]
    assert parity(model, file, path, data.commands[a:a + 500]) <= 1e-4


def test_compare_writes_rows_and_the_noise_floor(data, tmp_path):
    result = run_compare(data, tmp_path, epochs_scale=0.03, only=["MLP, current command only", "LSTM-32 (seq 100)"],
                         progress=False)
    names = [r["name"] for r in result["rows"]]
    assert names == ["LSTM-32", "MLP, current command only"]
    for r in result["rows"]:
        assert r["mae_kg"] == pytest.approx(r["mae_N"] / 9.80665) and r["parameters"] > 0
    floor = result["noise_floor"]
    # the row is what the simulator measured while collecting, |tension - tension_clean| per run, over every tick
    runs = [r["noise_floor"] for r in data.meta["runs"]]
    ticks = sum(r["ticks"] for r in runs)
    assert len(runs) >= 2 and ticks == data.identity["rows"]
    assert floor["mae_N"] == pytest.approx(sum(r["mae_N"] * r["ticks"] for r in runs) / ticks, rel=1e-9)
    assert floor["rmse_N"] == pytest.approx((sum(r["rmse_N"] ** 2 * r["ticks"] for r in runs) / ticks) ** 0.5,
                                            rel=1e-9)
    assert floor["mae_kg"] == pytest.approx(floor["mae_N"] / 9.80665)
    # and it is the sensor model's floor (host/sim/robot.toml [sensor]): the slow drift, 8 counts rms, plus the
    # 6-count white noise of each 20 kHz sample through the 255/256 filter (0.27 counts), at 50 counts/N:
    # sd 0.160 N, a mean |.| of sd * sqrt(2/pi) = 0.128 N. Tolerance: the drift's 600 s time constant is longer
    # than this 240 s recording, so each run and cable sees about one draw of it, ~7 tick-weighted half-normal
    # draws here, whose mean has a relative sd of sqrt(pi/2 - 1)/sqrt(7) = 0.29; +-50 % is 1.7 of those (measured:
    # 0.123 N with this seed, 0.112 and 0.160 N with seeds 3 and 4). Outside it: the drift left out (0.004 N), a
    # floor in counts (6.4), the drift counted twice (0.18 N or more), the white noise unfiltered (0.14 N sd -> 0.17).
    cfg = load_config()
    a = 1 - 2.0 ** -cfg.si("sensor.filter_shift")
    white = (cfg.si("sensor.noise") ** 2 + 1 / 12) * (1 - a) / (1 + a)  # variance of the filtered noise, counts^2
    expected = np.sqrt(white + cfg.si("sensor.drift") ** 2) / cfg.si("sensor.gain") * np.sqrt(2 / np.pi)
    assert expected == pytest.approx(0.1277, abs=1e-4)
    assert floor["mae_N"] == pytest.approx(expected, rel=0.5)


def test_noise_floor_matches_a_noise_free_twin(default_config):
    cfg = default_config.with_overrides({"sensor.drift_time": (1.0, "s")})  # fast drift: a short run samples it
    quiet = cfg.with_overrides({"sensor.noise": (0.0, ""), "sensor.drift": (0.0, "")})
    noisy, clean = SimulatedRobot(cfg, seed=5), SimulatedRobot(quiet, seed=5)
    rng = np.random.default_rng(0)
    cmd = noisy.home_cables() + np.cumsum(rng.normal(0, 0.03, (20000, 3)), axis=0).clip(-2, 4)
    diff = noisy.step(cmd).tension - clean.step(cmd).tension
    assert np.abs(diff).mean() == pytest.approx(noisy.noise_floor()["mae_N"], rel=0.15)


def make_recording(root, commands, tension):
    prepare_directory(root, resume=False, overwrite=False)
    w = RecordingWriter(root, 100.0)
    w.write_meta({"format": FORMAT, "rate_hz": 100.0, "band": [5, 40], "runs": [{"run": 0}], "seed": 0})
    n = len(commands)
    cols = {name: np.zeros(n) for name in SCHEMA.names}
    cols.update(t=np.arange(n) / 100.0, run=np.zeros(n, np.int16), segment=np.zeros(n, np.int32),
                sleeping=np.zeros(n, bool), band_violation=np.zeros(n, bool))
    for i in range(3):
        cols[f"command_{i + 1}"] = commands[:, i]
        cols[f"tension_{i + 1}"] = tension[:, i]
    if n:
        w.append(cols)
    w.close()


def test_bad_recordings_are_clear_errors(tmp_path):
    make_recording(tmp_path / "empty", np.zeros((0, 3)), np.zeros((0, 3)))
    with pytest.raises(DataError, match="empty"):
        load_dataset(tmp_path / "empty")
    make_recording(tmp_path / "short", np.ones((500, 3)), np.ones((500, 3)))
    with pytest.raises(DataError, match="at least"):
        load_dataset(tmp_path / "short")
    tension = np.ones((6000, 3))
    tension[1234, 2] = np.nan
    make_recording(tmp_path / "nan", np.ones((6000, 3)), tension)
    with pytest.raises(DataError, match="NaN.*row 1234"):
        load_dataset(tmp_path / "nan")
    make_recording(tmp_path / "two", np.ones((6000, 3)), np.ones((6000, 3)))
    part = next((tmp_path / "two").glob("part-*.parquet"))
    table = pq.read_table(part)
    pq.write_table(table.drop(["tension_3", "command_3"]), part)  # a two-cable recording
    with pytest.raises(DataError, match="tension_3"):
        load_dataset(tmp_path / "two")


def test_model_for_another_robot_is_refused(data, rec, tmp_path, capsys):
    train(TrainConfig(**{**TINY, "epochs": 1}), data, tmp_path / "m", progress=False)
    other_cfg = tmp_path / "stiffer.toml"
    other_cfg.write_text('[backbone]\nbending_stiffness = { value = 4.0e4, unit = "N*mm**2" }\n')
    other = tmp_path / "other"
    assert main(["collect", "--out", str(other), "--minutes", "1", "--quiet", "--robot-config", str(other_cfg)]) == 0
    capsys.readouterr()
    rc = main(["plot", "predictions", str(tmp_path / "m.pt"), str(other), "--out", str(tmp_path / "p.png")])
    err = capsys.readouterr().err
    assert rc == 2 and "another robot configuration" in err and "backbone" in err
    assert main(["plot", "predictions", str(tmp_path / "m.pt"), str(rec), "--out", str(tmp_path / "p.png")]) == 0
    assert (tmp_path / "p.png").read_bytes()[:4] == b"\x89PNG"
    assert "span_errors" in json.loads((tmp_path / "p.json").read_text())


def test_train_cli_bad_input(tmp_path, capsys):
    rc = main(["train", "--data", str(tmp_path / "missing"), "--out", str(tmp_path / "m")])
    assert rc == 2 and "not a directory" in capsys.readouterr().err
    rc = main(["plot", "predictions", str(tmp_path / "nope.pt"), str(tmp_path), "--out", str(tmp_path / "p.png")])
    assert rc == 2 and "does not exist" in capsys.readouterr().err


def test_every_arch_builds_and_is_causal():
    for arch, hidden, seq in (("lstm", 8, 20), ("gru", 8, 20), ("cnn", 4, 10), ("window-mlp", 8, 12), ("mlp", 8, 1)):
        m = build(arch, hidden, seq).eval()
        x = torch.randn(1, 80, 3)
        y2 = x.clone()
        y2[:, 60:] += 5.0  # change the future
        with torch.no_grad():
            a, b = m(x)[0], m(y2)[0]
        assert torch.equal(a[:, :60], b[:, :60]), arch  # outputs never depend on later commands


def test_bench_train_reports_the_ratio_to_a_long_run(data, rec, tmp_path):
    from host.bench import bench_train

    train(TrainConfig(**{**TINY, "epochs": 2}), data, tmp_path / "long", progress=False)
    train(TrainConfig(**{**TINY, "epochs": 1}), data, tmp_path / "short", progress=False)
    result = bench_train(rec, tmp_path / "long.pt", candidate_path=tmp_path / "short.pt")
    assert result["ratio_to_long_run"] == pytest.approx(result["final_val_mae_N"] / result["long_run_val_mae_N"])
    assert result["epochs"] == 1 and result["long_run_epochs"] == 2


def test_the_papers_sgd_recipe_is_available(data, tmp_path):
    file = train(TrainConfig(**{**TINY, "epochs": 1, "optimizer": "sgd"}), data, tmp_path / "sgd", progress=False)
    assert file["config"]["optimizer"] == "sgd" and TrainConfig(optimizer="sgd").learning_rate() == 0.005
    # its steps learn: one epoch against the same start left where it was (measured: 3.84 N against 4.68 N)
    still = train(TrainConfig(**{**TINY, "epochs": 1, "optimizer": "sgd", "lr": 0.0}), data, tmp_path / "still",
                  progress=False)
    assert file["validation"]["streaming"]["mae_N"] < 0.9 * still["validation"]["streaming"]["mae_N"]


def test_state_noise_perturbs_the_carried_state_reproducibly_and_is_off_at_zero():
    from host.learn.train import _perturb_state

    state = (torch.full((1, 4, 8), 2.0), torch.zeros((1, 4, 8)))
    assert _perturb_state(state, 0.0, torch.Generator().manual_seed(1)) is state
    a = _perturb_state(state, 0.05, torch.Generator().manual_seed(1))
    b = _perturb_state(state, 0.05, torch.Generator().manual_seed(1))
    assert all(torch.equal(x, y) for x, y in zip(a, b, strict=True))
    spread = (a[0] - state[0]).std().item()
    assert 0.1 < spread < 0.2  # 5 % of (1 + |2|)
    assert 0.03 < (a[1] - state[1]).std().item() < 0.07


def test_state_noise_changes_training_and_is_recorded(data, tmp_path):
    plain = train(TrainConfig(**TINY, state_noise=0.0), data, tmp_path / "plain", progress=False)
    noisy = train(TrainConfig(**TINY), data, tmp_path / "noisy", progress=False)
    assert noisy["config"]["state_noise"] == 0.05 and plain["config"]["state_noise"] == 0.0
    assert any(not torch.equal(plain["state_dict"][k], noisy["state_dict"][k]) for k in plain["state_dict"])


def test_export_can_put_the_papers_deadband_in_the_blob(tmp_path, capsys):
    file = torch.load("models/lstm64.pt", weights_only=False)  # trained with the default, rest-quantile deadband
    paper = [round(DEADBAND_FACTOR * e * 1000) for e in file["validation"]["streaming"]["mae_N_per_cable"]]
    own = [round(v * 1000) for v in file["deadband_N"]]
    for choice, expected in (("paper", paper), ("model", own)):
        out = tmp_path / choice
        assert main(["export-weights", "models/lstm64.pt", "--out", str(out), "--no-eval", "--deadband", choice]) == 0
        assert json.loads((out / "weights.json").read_text())["deadband_mN"] == expected
    assert paper != own


# --------------------------------------------------------------------------- said up front, not after the run
@pytest.fixture(scope="module")
def minute(tmp_path_factory):
    """A minute of the default robot: too short for a calibration stream (8000 ticks) or the export's evaluation."""
    from conftest import collected

    return collected(tmp_path_factory, "minute", 60.0, seed=4)


def test_what_a_short_recording_cannot_give_is_said_before_training_and_the_run_still_ends(minute, tmp_path, capsys):
    from host.cli import main

    out = tmp_path / "m"
    assert main(["train", "--data", str(minute), "--out", str(out), "--epochs", "1", "--hidden", "48",
                 "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "LSTM-32/64: an LSTM-48 trains and scores here" in err  # the firmware's sizes, from the spec
    assert main(["train", "--data", str(minute), "--out", str(tmp_path / "m32"), "--epochs", "1", "--hidden", "32",
                 "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "no stretch of the training block is 8000 ticks long" in err
    file = torch.load(tmp_path / "m32.pt", weights_only=False)
    assert "activation_ranges" not in file and not (tmp_path / "m32.ckpt").exists()


def test_export_says_at_once_that_a_short_recording_cannot_evaluate_it(minute, tmp_path, capsys):
    import time

    from host.cli import main

    started = time.process_time()
    assert main(["export-weights", "models/lstm32.pt", "--data", str(minute), "--out", str(tmp_path / "w")]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert len(err) == 1 and "too short to evaluate the quantized model on" in err[0] and "--no-eval" in err[0], err
    assert not (tmp_path / "w").exists()
    assert time.process_time() - started < 20  # before the activation ranges' work (CPU time, not wall)


def test_rest_points_are_counted_from_the_commands_before_training(minute):
    from host.learn.train import REST_POINTS_MIN, rest_points_warning

    data = load_dataset(minute)
    assert rest_points_warning(data) is None or "rest ticks" in rest_points_warning(data)
    never_stops = np.cumsum(np.full_like(data.commands, 1e-3), axis=0)  # every tick moves
    data.commands = never_stops
    a, b = data.validation[-1]
    data.validation = [(a + 1, b)]  # not a power-on either (whose first tick is a rest): no rest at all
    with pytest.raises(DataError, match="no rest long enough"):
        rest_points_warning(data)
    few = never_stops.copy()
    few[a + 300:a + 300 + REST_POINTS_MIN // 4] = few[a + 300]  # one short stop: a few hundred rest ticks
    data.commands = few
    line = rest_points_warning(data)
    assert line is not None and f"fewer than the {REST_POINTS_MIN}" in line
