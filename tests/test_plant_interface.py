"""Another robot behind the plant interface: --plant on the CLI, limits, identities, the noise floor and SITL."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from host.cli import main
from host.collect import CollectionError, collect
from host.compare import noise_floor
from host.plant import Plant, PlantLimits, PlantSamples, load_plant, plant_identity
from host.plants.springs import SpringRobot
from host.recording import open_recording
from host.surface import BandError, TensionBand
from host.train import DataError, check_same_robot, load_dataset

SPRINGS = "host.plants.springs:SpringRobot"
HOST = Path(sys.executable).with_name("host")


def springs_factory(**params):
    return lambda seed, run: SpringRobot(seed=int(np.random.SeedSequence([seed, run]).generate_state(1)[0]), **params)


# --------------------------------------------------------------------------- naming a plant
@pytest.mark.parametrize("spec, says", [
    ("nosuchmodule:Robot", "cannot import nosuchmodule"),
    ("host.plants.springs:Nope", "has no Nope"),
    ("host.plant:Tube", "is not a host.plant.Plant"),
    ("host.plant:plant_identity", "must accept a keyword argument seed"),
    ("nosuchentrypoint", "no such plant"),
    ("host.plants.springs:", "write it as module:Class"),
])
def test_a_bad_plant_is_one_line_and_a_non_zero_exit(spec, says, tmp_path, capsys):
    for argv in (["collect", "--out", str(tmp_path / "r"), "--minutes", "1", "--quiet", "--plant", spec],
                 ["sim", "sweep", "--out", str(tmp_path / "s"), "--plant", spec]):
        assert main(argv) != 0
        err = capsys.readouterr().err.strip()
        assert says in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "r").exists()


def test_plant_and_robot_config_do_not_go_together(tmp_path, capsys):
    toml = tmp_path / "r.toml"
    toml.write_text("")
    assert main(["collect", "--out", str(tmp_path / "r"), "--minutes", "1", "--plant", SPRINGS,
                 "--robot-config", str(toml)]) != 0
    assert "--plant and --robot-config" in capsys.readouterr().err


def test_an_entry_point_names_a_plant(tmp_path):
    """A distribution on the path that declares a tendon_compliance.plants entry point, as a plugin package would."""
    dist = tmp_path / "site" / "springs_plugin-1.0.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: springs-plugin\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text(f"[tendon_compliance.plants]\nsprings = {SPRINGS}\n")
    env = {**os.environ, "PYTHONPATH": str(tmp_path / "site")}
    r = subprocess.run([str(HOST), "sim", "sweep", "--plant", "springs", "--out", str(tmp_path / "sweep"),
                        "--speeds", "2.5"], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    metrics = json.loads((tmp_path / "sweep" / "sweep.json").read_text())
    # the spring robot's friction: the pulled cable's tension depends on the direction of motion
    assert metrics["speeds"]["2.5"]["hysteresis_offset_N"] > 0.5
    r = subprocess.run([str(HOST), "sim", "sweep", "--plant", "sprongs", "--out", str(tmp_path / "x")],
                       capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode != 0 and "springs" in r.stderr.strip().splitlines()[-1]  # the installed names are listed
    assert load_plant(SPRINGS) is SpringRobot


# --------------------------------------------------------------------------- limits
class Unlimited(Plant):
    """A plant that states no limits (the default): the collector must refuse it rather than not clip."""

    rate_hz = 100.0

    def __init__(self, seed=0):
        self.inner = SpringRobot(seed=seed)

    @property
    def time(self):
        return self.inner.time

    def step(self, cables, stage=None, tip_force=None):
        return self.inner.step(cables)

    def home_cables(self):
        return self.inner.home_cables()

    def describe(self):
        return {"plant": "unlimited"}


def test_the_collector_refuses_a_plant_without_limits(tmp_path):
    with pytest.raises(CollectionError, match="states no limits"):
        collect(tmp_path / "r", lambda seed, run: Unlimited(seed), 30.0, TensionBand(5.0, 40.0), progress=False)


def test_the_collector_clips_to_the_plants_travel_and_checks_its_safe_tension(tmp_path):
    with pytest.raises(BandError):
        collect(tmp_path / "unsafe", springs_factory(max_safe_tension_N=30.0), 30.0, TensionBand(5.0, 40.0),
                progress=False)
    home = SpringRobot().home_cables()[0]
    travel = (home - 4.0, home + 4.0)  # narrower than the coverage recipe's excursions
    collect(tmp_path / "r", springs_factory(travel_mm=travel), 240.0, TensionBand(5.0, 40.0), seed=1,
            progress=False)
    cmd = open_recording(tmp_path / "r").cable_array("command")
    assert cmd.min() >= travel[0] - 1e-5 and cmd.max() <= travel[1] + 1e-5  # float32 columns
    assert np.isclose(cmd.max(), travel[1], atol=1e-4) or np.isclose(cmd.min(), travel[0], atol=1e-4)  # it did clip
    with pytest.raises(ValueError):
        PlantLimits((5.0, 1.0), 10.0)


# --------------------------------------------------------------------------- the whole chain from the CLI
@pytest.fixture(scope="module")
def springs_recording(tmp_path_factory):
    root = tmp_path_factory.mktemp("springs") / "rec"
    assert main(["collect", "--plant", SPRINGS, "--out", str(root), "--minutes", "6", "--seed", "3", "--quiet"]) == 0
    return root


def test_collect_train_evaluate_with_another_plant(springs_recording, tmp_path, capsys):
    meta = open_recording(springs_recording).meta
    assert meta["plant"]["plant"] == "springs" and "robot_config" not in meta["plant"]
    assert plant_identity(meta["plant"])["k_cable_N_per_mm"] == 4.0
    model = tmp_path / "m.pt"
    assert main(["train", "--data", str(springs_recording), "--out", str(model), "--arch", "lstm", "--hidden", "16",
                 "--seq", "100", "--epochs", "8", "--batch", "4", "--ema", "0", "--lr", "0.01", "--quiet"]) == 0
    capsys.readouterr()
    assert main(["evaluate", str(model), str(springs_recording), "--json", str(tmp_path / "e.json")]) == 0
    numbers = json.loads((tmp_path / "e.json").read_text())
    (row,) = numbers["recordings"]
    # far better than the spread of the tension itself: it learned the springs
    spread = float(np.abs(load_dataset(springs_recording).tension - 15.0).mean())
    assert row["mae_N"] < 0.5 * spread, (row, spread)
    assert main(["evaluate", str(model), "--suite", "--plant", SPRINGS, "--seeds", "1",
                 "--json", str(tmp_path / "s.json")]) == 0
    suite = json.loads((tmp_path / "s.json").read_text())
    assert suite["robot"]["matches_model"] and suite["robot"]["plant"] == "springs"
    # the built-in simulator's robot is another robot: its recordings are refused to this model, and back
    import torch

    file = torch.load(model, weights_only=False)
    sim_model = torch.load("models/lstm64.pt", weights_only=False)
    data = load_dataset(springs_recording)
    check_same_robot(file, data)
    with pytest.raises(DataError, match="another robot"):
        check_same_robot(sim_model, data)
    # and one built with other springs
    other = SpringRobot(k_cable=5.0).describe()
    data.robot = plant_identity(other)
    with pytest.raises(DataError, match="another robot"):
        check_same_robot(file, data)


def test_the_noise_floor_comes_from_the_plants_noise_free_reading(springs_recording):
    floor = noise_floor(load_dataset(springs_recording))
    assert floor["source"] == "measured by the plant"
    # the analytic floor of white noise through the spring robot's filter, within sampling error
    assert floor["mae_N"] == pytest.approx(SpringRobot().noise_floor()["mae_N"], rel=0.03)


def test_the_simulators_noise_free_reading_gives_its_floor(default_config):
    from host.sim import SimulatedRobot

    cfg = default_config.with_overrides({"sensor.drift_time": (1.0, "s")})  # fast drift: a short run samples it
    robot = SimulatedRobot(cfg, seed=5)
    rng = np.random.default_rng(0)
    cmd = robot.home_cables() + np.cumsum(rng.normal(0, 0.03, (20000, 3)), axis=0).clip(-2, 4)
    s = robot.step(cmd)
    diff = s.tension - s.tension_clean
    assert np.abs(diff).mean() == pytest.approx(robot.noise_floor()["mae_N"], rel=0.15)
    # unlike tension_true, which differs from the reading by the filter's lag as well
    assert np.abs(s.tension - s.tension_true).mean() > 1.5 * np.abs(diff).mean()
    parts = PlantSamples.concatenate([s, SimulatedRobot(cfg, seed=5).step(cmd[:10])])
    assert parts.tension_clean.shape == (20010, 3)


# --------------------------------------------------------------------------- SITL
def test_sitl_runs_the_firmware_against_another_plant(program):
    from host.serial_plant import SerialPlant
    from host.sitl import Sitl, SitlError, Trace

    robot = SpringRobot(seed=4)
    trace = Trace()
    with Sitl(program, plant=robot, scenario=trace) as sitl:
        assert sitl.robot is robot
        plant = SerialPlant(sitl.port, home_mm=robot.home_cables())
        try:
            home = robot.home_cables()
            ramp = home + np.concatenate([np.linspace(0, 6, 300), np.full(100, 6.0), np.linspace(6, -2, 400)])[:, None] \
                * np.array([1.0, -0.3, 0.5])
            s = plant.step(ramp)
        finally:
            plant.close()
    # the same robot driven by the same commands outside SITL: it sat at rest at home until collection began
    true_t = SpringRobot(seed=4).step(ramp).tension_true
    assert trace.rows and len(s) == len(ramp)
    # the firmware's filtered, calibrated reading of the springs' analogue gauges (1-2 % gain, a few counts of
    # offset off the nominal calibration, and a tick or two of lag on the ramp)
    assert np.abs(s.tension - true_t).mean() < 0.6, np.abs(s.tension - true_t).mean(0)
    assert np.ptp(true_t[:, 0]) > 10.0  # the ramp really loaded and unloaded cable 1
    with pytest.raises(SitlError, match="AnalogGauges"):
        Sitl(program, plant=Unlimited())
    with pytest.raises(SitlError, match="runs at 50 Hz"):
        Sitl(program, plant=SpringRobot(rate_hz=50.0))
