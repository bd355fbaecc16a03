"""Ray jobs give the serial rows; sweeps enumerate their space; variant recordings train as they are; --device."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from host.cli import build_parser, main
from host.cli.common import simulator_factory
from host.data.collect import collect
from host.data.surface import TensionBand
from host.learn.compare import run_compare
from host.learn.train import TrainConfig, load_dataset, resolve_device, train
from host.sim import load_config

from host.cluster.bench import same_rows
from host.cluster.engine import Engine, Serial
from host.cluster.sweep import Range, Space, SweepError, run_sweep
from host.cluster.variants import VariantError, collect_variants, from_files, from_spec

# the tests that run Ray; the others (no ray imported, the missing extra, --device) run without the extra too
needs_ray = pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="the 'cluster' extra is not installed")

SOFT = Path(__file__).resolve().parents[1] / "host" / "sim" / "presets" / "perturbed" / "soft.toml"
ROWS = ["LSTM-32 (seq 100)", "GRU-64", "mlp"]  # a recurrent row, another architecture, a stateless one
SCALE = 0.0003  # 2 epochs of LSTM-32 on 120 s, 1 of the others


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    root = tmp_path_factory.mktemp("cluster") / "rec"
    collect(root, simulator_factory(load_config()), 120.0, TensionBand(5.0, 40.0), seed=2, progress=False)
    return root


@pytest.fixture(scope="module")
def data(rec):
    return load_dataset(rec)


@pytest.fixture(scope="module")
def engine():
    """One local Ray of 2 workers for the module; the commands' own Engines join it instead of starting theirs."""
    with Engine(workers=2) as e:
        yield e


def test_host_and_its_other_commands_never_import_ray():
    code = ("import sys; from host.cli import build_parser; build_parser(); import host.cluster.engine, "
            "host.cluster.sweep, host.cluster.variants, host.cluster.bench, host.learn.compare, host.learn.train; "
            "print(sorted(m for m in sys.modules if m == 'ray' or m.startswith('ray.')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_without_ray_each_command_says_so_in_one_line(rec, tmp_path, monkeypatch, capsys):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "ray" else real(name, *a))
    for argv, command in (
            (["compare", "--data", str(rec), "--json", str(tmp_path / "c.json"), "--workers", "2"], "host compare"),
            (["sweep", "--data", str(rec), "--out", str(tmp_path / "s")], "host sweep"),
            (["collect-variants", "--out", str(tmp_path / "v"), "--minutes", "1", "--robot-config", "paper-like",
              "--workers", "2"], "host collect-variants"),
            (["bench", "sweep", "--data", str(rec)], "host bench sweep")):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err == (f"host: error: {command} needs the 'cluster' extra (ray is not installed): "
                       "pip install 'tendon-compliance[cluster]'\n")
    assert not (tmp_path / "s").exists() and not (tmp_path / "v").exists()
    # and a serial compare or collection needs no ray at all
    serial = Serial()
    assert serial.map(lambda x, s: x + s, [1, 2], shared=10) == [11, 12]


@needs_ray
def test_compare_on_two_ray_workers_gives_the_serial_rows_bit_for_bit(rec, data, engine, tmp_path):
    serial = run_compare(data, tmp_path, epochs_scale=SCALE, only=ROWS, progress=False)
    assert [r["label"] for r in serial["rows"]] == ["LSTM-32 (seq 100)", "MLP, current command only",
                                                    "GRU-64 (seq 200)"]
    parallel = run_compare(data, tmp_path, epochs_scale=SCALE, only=ROWS, progress=False, engine=engine)
    assert same_rows(serial["rows"], parallel["rows"])  # mae_N etc. compared with ==, not approx
    assert parallel["noise_floor"] == serial["noise_floor"]
    # the command line: the same rows in its JSON
    out = tmp_path / "cmp.json"
    assert main(["compare", "--data", str(rec), "--json", str(out), "--epochs-scale", str(SCALE), "--only", *ROWS,
                 "--workers", "2", "--quiet"]) == 0
    assert same_rows(serial["rows"], json.loads(out.read_text())["rows"])
    # another seed gives other numbers: the comparison above can tell rows apart
    other = run_compare(data, tmp_path, epochs_scale=SCALE, only=ROWS[:1], seed=1, progress=False,
                        engine=engine)
    assert other["rows"][0]["mae_N"] != serial["rows"][0]["mae_N"]


@needs_ray
def test_engine_returns_results_in_order_and_raises_a_jobs_own_error(engine):
    assert engine.slots() == 2
    # costliest first: the long job is submitted first, yet its result is still first in the list
    # (lambdas: Ray's workers cannot import this test module, so the jobs travel by value)
    assert engine.map(lambda x, s: x * x + s, [1, 2, 3], shared=0, cost=lambda x: -x) == [1, 4, 9]
    with pytest.raises(ZeroDivisionError):
        engine.map(lambda x, s: s / x, [1, 0], shared=1)


@needs_ray
def test_local_workers_run_at_the_drivers_priority(engine):
    # Ray's default niceness 15 starves the jobs beside any busy process: 4 % of a core each on a loaded machine
    import os

    assert engine.map(lambda x, s: os.nice(0), [0, 1]) == [os.nice(0)] * 2


@needs_ray
def test_sweep_grid_enumerates_the_space_and_matches_serial_training(rec, data, engine, tmp_path):
    out = tmp_path / "sweep"
    assert main(["sweep", "--data", str(rec), "--out", str(out), "--arch", "lstm,gru", "--hidden", "4,8", "--seq", "50",
                 "--batch", "8", "--epochs", "2", "--ema", "0", "--workers", "2", "--quiet"]) == 0
    result = json.loads((out / "sweep.json").read_text())
    points = [(r["arch"], r["hidden"]) for r in result["rows"]]
    assert points == [("lstm", 4), ("lstm", 8), ("gru", 4), ("gru", 8)]  # every point once, the grid's order
    assert result["space"]["search"] == "grid" and result["space"]["samples"] == 4
    assert (out / "sweep.csv").read_text().count("\n") == 5 and (out / "tune").is_dir()
    assert result["best"] == min(result["rows"], key=lambda r: r["mae_N"])
    for row in result["rows"]:  # each trial is the serial training of its point, to the bit
        cfg = TrainConfig(arch=row["arch"], hidden=row["hidden"], seq=50, batch=8, epochs=2, ema=0.0, seed=0,
                          threads=1)
        file = train(cfg, data, tmp_path / "serial", progress=False)
        assert file["validation"]["streaming"]["mae_N"] == row["mae_N"]
        assert file["parameters"] == row["parameters"]
    assert main(["sweep", "--data", str(rec), "--out", str(out), "--workers", "2"]) == 2  # not over a sweep


@needs_ray
def test_random_search_draws_inside_its_ranges_reproducibly_and_trains_each_draw_with_each_seed(data, engine,
                                                                                                  tmp_path):
    space = Space({"arch": ["lstm"], "hidden": Range(4, 8), "seq": [50], "lr": Range(1e-3, 1e-2), "batch": [8],
                   "seed": [0, 1]}, samples=2, search_seed=3)
    recipe = {"epochs": 1, "ema": 0.0}
    first = run_sweep(data, space, recipe, tmp_path / "a", engine)["rows"]
    again = run_sweep(data, space, recipe, tmp_path / "b", engine)["rows"]
    assert len(first) == space.size() == 4
    assert [(r["hidden"], r["lr"], r["seed"], r["mae_N"]) for r in first] == \
           [(r["hidden"], r["lr"], r["seed"], r["mae_N"]) for r in again]
    draws = {(r["hidden"], r["lr"]) for r in first}
    assert len(draws) == 2  # two draws, each trained with seeds 0 and 1
    assert sorted(r["seed"] for r in first) == [0, 0, 1, 1]
    for hidden, lr in draws:
        assert 4 <= hidden <= 8 and 1e-3 <= lr <= 1e-2
    with pytest.raises(SweepError, match="--samples"):
        Space({"hidden": Range(4, 8)})  # a range in a grid
    with pytest.raises(SweepError, match="--seeds"):
        Space({"seed": Range(1, 3)}, samples=2)


@needs_ray
def test_variant_recordings_load_and_train_as_they_are(engine, tmp_path):
    spec = tmp_path / "spec.toml"
    spec.write_text('count = 2\nseed = 5\n[backbone]\nbending_stiffness = { min = 1.5e4, max = 3.5e4, '
                    'unit = "N*mm**2" }\n[sensor]\nnoise = { values = [4.0, 8.0], unit = "" }\n')
    drawn = from_spec(spec)
    assert [v.name for v in drawn] == ["variant-000", "variant-001"]
    stiff = [v.drawn["backbone.bending_stiffness"][0] for v in drawn]
    assert all(1.5e4 <= s <= 3.5e4 for s in stiff) and stiff[0] != stiff[1]
    assert [v.drawn for v in from_spec(spec)] == [v.drawn for v in drawn]  # the spec's seed: the same robots again
    variants = from_files(["paper-like", str(SOFT)]) + drawn
    assert [v.name for v in variants[:2]] == ["paper-like", "soft"]
    out = tmp_path / "robots"
    doc = collect_variants(out, variants, 120.0, TensionBand(5.0, 40.0), engine, seed=4)
    assert [v["name"] for v in doc["variants"]] == [v.name for v in variants]
    for k, v in enumerate(variants):
        data = load_dataset(out / v.name)  # the project's loader, the recording as written
        assert data.robot_config == v.document  # each recording is of its own robot
        assert load_config(out / f"{v.name}.toml").as_document() == v.document
        assert doc["variants"][k]["seed"] == 4 + k and doc["variants"][k]["rows"] == data.identity["rows"]
    assert load_dataset(out / "soft").robot_config != load_dataset(out / "paper-like").robot_config
    file = train(TrainConfig(arch="lstm", hidden=4, seq=50, epochs=1, batch=8), load_dataset(out / "soft"),
                 tmp_path / "m", progress=False)
    assert np.isfinite(file["validation"]["streaming"]["mae_N"])
    # a job on a Ray worker records what this process records
    serial = collect_variants(tmp_path / "serial", variants[1:2], 120.0, TensionBand(5.0, 40.0), Serial(), seed=5)
    assert serial["variants"][0]["rows"] == doc["variants"][1]["rows"]
    a, b = load_dataset(tmp_path / "serial" / "soft"), load_dataset(out / "soft")
    assert np.array_equal(a.tension, b.tension) and np.array_equal(a.commands, b.commands)
    with pytest.raises(VariantError, match="'backbone.no_such_key'"):
        spec.write_text('count = 1\n[backbone]\nno_such_key = { min = 1, max = 2, unit = "" }\n')
        from_spec(spec)
    with pytest.raises(VariantError, match="exists"):
        collect_variants(out, variants[:1], 120.0, TensionBand(5.0, 40.0), engine)


@needs_ray
def test_collect_variants_command(tmp_path, engine, capsys):
    out = tmp_path / "v"
    assert main(["collect-variants", "--out", str(out), "--minutes", "0.6", "--robot-config", "paper-like",
                 "--robot-config", str(SOFT), "--workers", "2", "--quiet"]) == 0
    assert "recorded 2 robots" in capsys.readouterr().out
    index = json.loads((out / "variants.json").read_text())
    assert [v["name"] for v in index["variants"]] == ["paper-like", "soft"]
    assert main(["collect-variants", "--out", str(tmp_path / "w"), "--minutes", "1"]) == 2
    assert "--robot-config FILE (repeated) or as --randomize SPEC" in capsys.readouterr().err


@needs_ray
def test_bench_sweep_reports_a_speedup_and_identical_rows(rec, engine, tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["bench", "sweep", "--data", str(rec), "--only", "mlp", "--epochs-scale", "0.0001", "--repeat", "1",
                 "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["rows_identical"] is True and result["jobs"] == 1 and result["speedup"] > 0
    assert len(result["serial_seconds_all"]) == len(result["parallel_seconds_all"]) == 1


def test_train_device_cpu_is_the_default_auto_picks_what_is_there_cuda_says_why_not(rec, data, tmp_path, capsys):
    args = build_parser().parse_args(["train", "--data", "r", "--out", "m"])
    assert args.device == "cpu"
    assert resolve_device("cpu") == torch.device("cpu")
    cfg = TrainConfig(arch="lstm", hidden=4, seq=50, epochs=2, batch=8)
    default = train(cfg, data, tmp_path / "default", progress=False)
    auto = train(cfg, data, tmp_path / "auto", progress=False, device="auto")
    assert default["device"] == "cpu"
    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU: auto is cuda, and cuda trains")
    assert resolve_device("auto") == torch.device("cpu") and auto["device"] == "cpu"
    assert all(torch.equal(a, b) for a, b in zip(default["state_dict"].values(), auto["state_dict"].values()))
    assert main(["train", "--data", str(rec), "--out", str(tmp_path / "gpu" / "m"), "--device", "cuda"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("host: error: --device cuda: ")
    assert "docs/installation.md" in err or "sees no GPU" in err
    assert not (tmp_path / "gpu").exists()  # refused before anything was made


def _one_line(err: str) -> str:
    assert err.count("\n") == 1 and err.startswith("host: error: ") and "Traceback" not in err, err
    return err


@needs_ray
def test_sweep_interrupted_keeps_the_finished_rows_and_exits_130(rec, engine, tmp_path, capsys, monkeypatch):
    import os
    import signal

    import host.cli.cluster as cli_cluster

    def ctrl_c(done, total, config, metrics):  # Ctrl-C as the first trial finishes; Tune catches it
        if done == 1:
            os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(cli_cluster, "_trial_line", ctrl_c)
    out = tmp_path / "sweep"
    code = main(["sweep", "--data", str(rec), "--out", str(out), "--hidden", "4,5,6,7,8,9", "--seq", "50",
                 "--batch", "8", "--epochs", "3", "--ema", "0", "--workers", "2"])
    err = capsys.readouterr().err
    assert code == 130, err
    assert "Traceback" not in err and "KeyError" not in err
    k = len(json.loads((out / "sweep.json").read_text())["rows"])
    assert f"host: interrupted after {k} of 6 trials\n" in err and 1 <= k < 6


@needs_ray
def test_sweep_a_trials_own_error_is_one_line(rec, engine, tmp_path, capsys):
    # seed -1 passes the sweep's parsing but numpy refuses it inside the trial (a ValueError, not a DataError)
    assert main(["sweep", "--data", str(rec), "--out", str(tmp_path / "s"), "--hidden", "4", "--seq", "50",
                 "--batch", "8", "--epochs", "1", "--seeds", "-1", "--workers", "2", "--quiet"]) == 2
    err = _one_line(capsys.readouterr().err)
    assert "trial (" in err and "seed -1" in err and "ValueError" in err


@needs_ray
def test_threads_beyond_the_cpus_are_refused_not_left_waiting(rec, engine, tmp_path, capsys):
    assert main(["sweep", "--data", str(rec), "--out", str(tmp_path / "s"), "--threads", "4", "--workers", "2",
                 "--epochs", "1", "--quiet"]) == 2
    assert _one_line(capsys.readouterr().err) == \
        "host: error: --threads 4 needs 4 CPUs per job; --workers 2 gives 2\n"
    assert not (tmp_path / "s").exists()
    assert main(["compare", "--data", str(rec), "--json", str(tmp_path / "c.json"), "--only", "mlp", "--threads", "3",
                 "--workers", "2", "--quiet"]) == 2
    assert _one_line(capsys.readouterr().err) == \
        "host: error: --threads 3 needs 3 CPUs per job; --workers 2 gives 2\n"
    # no --workers: the largest node of the running Ray (the fixture's 2 CPUs) decides
    from host.cluster.engine import ClusterError
    with Engine() as joined, pytest.raises(ClusterError, match="--threads 3 needs 3 CPUs per job; the largest node"):
        joined.map(lambda x, s: x, [1], cpus=3)


@needs_ray
def test_collect_variants_never_replaces_an_index_or_a_robot_file_unasked(tmp_path, capsys):
    out = tmp_path / "v"
    out.mkdir()
    (out / "variants.json").write_text("{}\n")
    argv = ["collect-variants", "--out", str(out), "--minutes", "0.2", "--robot-config", "paper-like", "--quiet"]
    assert main(argv) == 2
    assert "variants.json' exists" in _one_line(capsys.readouterr().err)
    (out / "variants.json").unlink()
    (out / "paper-like.toml").write_text("# mine\n")
    assert main(argv) == 2
    assert "paper-like.toml' exists" in _one_line(capsys.readouterr().err)
    assert (out / "paper-like.toml").read_text() == "# mine\n" and not (out / "paper-like").exists()
    assert main(argv + ["--overwrite"]) == 0
    assert (out / "paper-like.toml").read_text() != "# mine\n" and (out / "variants.json").exists()
    capsys.readouterr()
    # a robot config inside --out is never written over by its own NAME.toml, --overwrite or not
    mine = tmp_path / "w" / "soft.toml"
    mine.parent.mkdir()
    mine.write_bytes(SOFT.read_bytes())
    for extra in ([], ["--overwrite"]):
        assert main(["collect-variants", "--out", str(mine.parent), "--minutes", "0.2", "--robot-config", str(mine),
                     "--quiet", *extra]) == 2
        assert "the robot config it is made from" in _one_line(capsys.readouterr().err)
    assert mine.read_bytes() == SOFT.read_bytes() and not (mine.parent / "soft").exists()


@needs_ray
@pytest.mark.parametrize("flag, value", [("--lr", "nan"), ("--lr", "inf"), ("--lr", "1e-3:inf"), ("--lr", "-1e-3"),
                                         ("--hidden", "0"), ("--seeds", "x")])
def test_sweep_refuses_a_value_that_is_no_recipe(rec, tmp_path, capsys, flag, value):
    assert main(["sweep", "--data", str(rec), "--out", str(tmp_path / "s"), f"{flag}={value}", "--quiet"]) == 2
    assert _one_line(capsys.readouterr().err).startswith(f"host: error: {flag}: ")
    assert not (tmp_path / "s").exists()


@needs_ray
def test_bench_sweep_refuses_an_only_that_names_no_row(rec, tmp_path, capsys):
    assert main(["bench", "sweep", "--data", str(rec), "--only", "bogus", "--repeat", "1"]) == 2
    assert "--only 'bogus' names no row" in _one_line(capsys.readouterr().err)


@needs_ray
@pytest.mark.parametrize("scheme", ["", "ray://"])
def test_an_address_nothing_listens_on_is_one_line_at_once(tmp_path, scheme):
    import socket

    with socket.socket() as s:  # a local port nothing listens on: bound, then closed
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"{scheme}127.0.0.1:{port}"
    done = subprocess.run([sys.executable, "-m", "host", "collect-variants", "--out", str(tmp_path / "v"),
                           "--minutes", "0.2", "--robot-config", "paper-like", "--address", address],
                          capture_output=True, text=True, timeout=90)  # Ray's own retries took ~14 minutes
    assert done.returncode == 2
    assert _one_line(done.stderr).startswith(f"host: error: cannot join the Ray cluster at '{address}'")
    assert not (tmp_path / "v").exists()
