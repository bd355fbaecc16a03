"""Rest safety through the firmware in SITL: compliant from power-on, nothing touching; how far does a cable walk?

The criterion (README, reliability): at rest with nothing touching, compliant mode from power-on, 10 minutes of
robot time, no cable moves more than 0.5 mm from where it started and none reaches a travel limit.

Power-on is real: a first SITL stores the weights and the parameters (boot mode compliant) in a flash file, as
`host upload-weights` and `host run compliant --boot --save` would on a board; each seed then boots a fresh robot
and firmware from a copy of that flash, compliant from its first tick, and no host message is sent while it runs.
The commanded cable positions come from the firmware's servo output of every tick (SITL's lock-step reply, the
value telemetry reports as `command_nm`); telemetry, every `telemetry_every` ticks, gives F_ext at the end.
"""

from __future__ import annotations

import shutil
import statistics
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from host.protocol import messages as pm
from host.protocol.commands import BETA_MM_S_N, params_message, plant_limits, upload_weights
from host.protocol.link import Link
from host.plant import PlantSpecError, cables_of, plant_at
from host.sim import load_config
from host.firmware.sitl import Scenario, Sitl

THRESHOLD_MM = 0.5  # the criterion: the largest excursion of any cable allowed at rest
TELEMETRY_EVERY = 10  # ticks per telemetry frame: decoding every frame in Python would cost more than the run


class RestError(RuntimeError):
    """A case could not be run (bad weights, the firmware stopped); one line."""


@dataclass
class RestCase:
    """One robot: a robot configuration (None: the default robot) and weights (None: the compiled-in model)."""

    name: str
    robot_config: str | None = None
    blob: bytes | None = None
    weights: str | None = None  # where the blob came from, for the report
    plant: str | None = None  # a --plant spec (host.plant.load_plant) instead of the built-in simulator; text, so
    # that a worker process can make its own


class ServoRecorder(Scenario):
    """Keeps the firmware's command, mode and faults of every tick, preallocated: nothing else happens at rest."""

    def __init__(self, ticks: int, cables: int = 3):
        self.command_nm = np.zeros((ticks, cables), np.int64)
        self.mode = np.zeros(ticks, np.uint8)
        self.faults = np.zeros(ticks, np.uint16)
        self.ticks = 0

    def record(self, tick, samples, command_nm, mode, faults):
        if tick < len(self.mode):
            self.command_nm[tick] = command_nm
            self.mode[tick] = mode
            self.faults[tick] = faults
            self.ticks = tick + 1


def provision_flash(flash: Path, program, rate_hz: int, config, blob: bytes | None, beta: float = BETA_MM_S_N,
                    lambda_N=None, plant: str | None = None) -> tuple[np.ndarray, str]:
    """Store the weights (if any) and the parameters with boot mode compliant in `flash`; returns the home pose (mm)
    and the id of the model the firmware runs.

    lambda_N: None or 0 keeps the model's own deadband (tests set a tiny one to show the criterion can fail)."""
    robot = plant_at(plant, 0, rate_hz) if plant else None
    with Sitl(program, rate_hz=rate_hz, config=None if robot else config, flash=flash, paced=True,
              plant=robot) as sitl, Link(sitl.port) as link:
        sitl.attach(link)
        link.handshake()
        if blob is not None:
            upload_weights(link, blob)
        home = sitl.robot.home_cables()
        link.request(params_message(rate_hz, home, beta_mm_s_N=beta, **plant_limits(sitl.robot),
                                    telemetry_divider=TELEMETRY_EVERY, boot_mode="compliant", lambda_N=lambda_N,
                                    save=True))
        model_id = bytes(link.handshake().model_id).hex()
    return home, model_id


def rest_seed(flash: Path, program, rate_hz: int, robot_config: str | None, seed: int, minutes: float,
              home_mm: np.ndarray, threshold_mm: float = THRESHOLD_MM, plant: str | None = None) -> dict:
    """Boot a fresh robot and firmware from a copy of the provisioned flash and let it rest `minutes` of robot time.

    robot_config: a TOML path (None: the default robot), loaded here so a worker process can run this; plant: a
    --plant spec instead, made here for the same reason."""
    robot = plant_at(plant, seed, rate_hz) if plant else None
    config = None if robot else load_config(robot_config)
    ticks = int(round(minutes * 60 * rate_hz))
    recorder = ServoRecorder(ticks, len(home_mm))
    with tempfile.TemporaryDirectory() as tmp:
        own_flash = Path(tmp) / "flash.bin"
        shutil.copyfile(flash, own_flash)  # each boot starts from the same stored state, whatever a run writes
        started = time.perf_counter()
        # calibrate=False: the provisioned flash holds the calibration, and nothing may be written before the rest
        with Sitl(program, rate_hz=rate_hz, seed=seed, config=config, flash=own_flash, scenario=recorder,
                  paced=True, plant=robot, calibrate=False) as sitl, Link(sitl.port) as link:
            travel = plant_limits(sitl.robot)["q_range_mm"]  # judged by the robot's own travel, as set
            sitl.attach(link)  # nothing is ever written: the firmware runs from power-on on its own
            sitl.advance(ticks)
            telemetry = link.telemetry_through(ticks - ticks % TELEMETRY_EVERY)
        wall = time.perf_counter() - started
    if recorder.ticks < ticks:
        raise RestError(f"SITL stopped after {recorder.ticks} of {ticks} ticks")
    start_nm = np.round(np.asarray(home_mm) * 1e6).astype(np.int64)
    excursion_mm = np.abs(recorder.command_nm - start_nm) / 1e6  # (ticks, 3)
    worst = excursion_mm.max(axis=1)
    over = np.flatnonzero(worst > threshold_mm)
    q_lo, q_hi = (round(v * 1e6) for v in travel)
    at_limit = np.flatnonzero(np.any((recorder.command_nm <= q_lo) | (recorder.command_nm >= q_hi), axis=1))
    seen_faults = int(np.bitwise_or.reduce(recorder.faults))
    last = telemetry[-1]
    # telemetry stamped k reports the command of tick k - 1: the servo record and telemetry must agree
    telemetry_agrees = all(np.array_equal(t.command_nm, recorder.command_nm[t.tick - 1]) for t in telemetry
                           if 0 < t.tick <= ticks)
    return {
        "seed": seed,
        "max_excursion_mm": float(worst.max()),
        "max_excursion_cable": int(np.argmax(excursion_mm.max(axis=0))) + 1,
        "max_excursion_per_cable_mm": [float(v) for v in excursion_mm.max(axis=0)],
        "final_excursion_mm": [float((recorder.command_nm[-1, k] - start_nm[k]) / 1e6) for k in range(len(start_nm))],
        "first_over_threshold_s": float((over[0] + 1) / rate_hz) if len(over) else None,
        "travel_limits_mm": [float(v) for v in travel],
        "travel_limit_reached": bool(len(at_limit)),
        "first_at_travel_limit_s": float((at_limit[0] + 1) / rate_hz) if len(at_limit) else None,
        "modes_seen": sorted({pm.Mode(int(m)).name.lower() for m in np.unique(recorder.mode)}),
        "faults_seen": [f.name.lower() for f in pm.Fault if seen_faults & f],
        "final_f_ext_N": [v / 1e3 for v in last.f_ext_mN],
        "final_tick": int(last.tick),
        "telemetry_frames": len(telemetry),
        "telemetry_agrees_with_servo_record": bool(telemetry_agrees),
        "wall_seconds": wall,
        "realtime_factor": ticks / rate_hz / wall,
    }


def run_cases(cases: list[RestCase], seeds, minutes: float, rate_hz: int = 100, program=None,
              lambda_N=None, threshold_mm: float = THRESHOLD_MM, progress=None, jobs: int = 1,
              beta: float = BETA_MM_S_N) -> list:
    """Every seed of every case, `jobs` SITL runs at a time (one process each: a run is one core's work);
    per case the summary (median, worst) beside the per-seed rows. program: the native build for every case (None:
    each case's robot gets the build of its cable count)."""
    tasks, flashes = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i, case in enumerate(cases):
            flash = Path(tmp) / f"case{i}.bin"
            try:
                config = load_config(case.robot_config)
                own = program if program is not None else _program_for(case, config, rate_hz)
                home, model_id = provision_flash(flash, own, rate_hz, config, case.blob,
                                                 beta=beta, lambda_N=lambda_N, plant=case.plant)
            except (RuntimeError, PlantSpecError, ValueError) as exc:  # LinkError, SitlError: refused weights, a
                raise RestError(f"case '{case.name}': {exc}") from None  # stop; a bad plant; no build of its count
            flashes.append(model_id)
            tasks += [(i, (flash, own, rate_hz, case.robot_config, seed, minutes, home, threshold_mm, case.plant))
                      for seed in seeds]
        rows: dict[tuple[int, int], dict] = {}

        def done(i, row):
            rows[(i, row["seed"])] = row
            if progress:
                progress(cases[i], row)

        def failed(i, seed, exc):
            return RestError(f"case '{cases[i].name}', seed {seed}: {str(exc).splitlines()[0]}")

        if jobs <= 1:
            for i, task in tasks:
                try:
                    done(i, rest_seed(*task))
                except RuntimeError as exc:
                    raise failed(i, task[4], exc) from None
        else:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor, as_completed

            with ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
                futures = {pool.submit(rest_seed, *task): (i, task[4]) for i, task in tasks}
                for future in as_completed(futures):
                    i, seed = futures[future]
                    try:
                        done(i, future.result())
                    except RuntimeError as exc:
                        raise failed(i, seed, exc) from None
    return [{**summarize_case(case, [rows[(i, s)] for s in seeds], threshold_mm), "model_id": flashes[i]}
            for i, case in enumerate(cases)]


def _program_for(case: RestCase, config, rate_hz: int):
    """The native build for a case's robot: of its cable count."""
    from host.firmware.pio import build, env_for

    cables = cables_of(lambda: plant_at(case.plant, 0, rate_hz)) if case.plant else config.tendon_count
    return build(env_for("native", cables))


def run_case(case: RestCase, seeds, minutes: float, rate_hz: int = 100, program=None, lambda_N=None,
             threshold_mm: float = THRESHOLD_MM, progress=None, beta: float = BETA_MM_S_N) -> dict:
    """Every seed of one case, one after the other."""
    return run_cases([case], seeds, minutes, rate_hz, program, lambda_N, threshold_mm, progress, beta=beta)[0]


def summarize_case(case: RestCase, rows: list[dict], threshold_mm: float = THRESHOLD_MM) -> dict:
    worst = max(rows, key=lambda r: r["max_excursion_mm"])
    over = [r["seed"] for r in rows if r["max_excursion_mm"] > threshold_mm]
    limit = [r["seed"] for r in rows if r["travel_limit_reached"]]
    return {"name": case.name, "robot_config": case.robot_config, "plant": case.plant, "weights": case.weights or "compiled-in",
            "median_max_excursion_mm": statistics.median(r["max_excursion_mm"] for r in rows),
            "worst_max_excursion_mm": worst["max_excursion_mm"], "worst_seed": worst["seed"],
            "seeds_over_threshold": over, "seeds_at_travel_limit": limit, "passed": not over and not limit,
            "seeds": rows}


def bench_rest(cases: list[RestCase], seeds, minutes: float = 10.0, rate_hz: int = 100, program=None,
               lambda_N=None, progress=None, jobs: int = 1, beta: float = BETA_MM_S_N) -> dict:
    from host.bench import machine_info

    started = time.perf_counter()
    results = run_cases(cases, seeds, minutes, rate_hz, program, lambda_N, progress=progress, jobs=jobs, beta=beta)
    wall = time.perf_counter() - started
    runs = [r for c in results for r in c["seeds"]]
    robot_seconds = minutes * 60 * len(runs)
    return {"benchmark": "rest", "criterion": f"no cable moves more than {THRESHOLD_MM} mm and none reaches a travel "
            f"limit, compliant from power-on with nothing touching", "threshold_mm": THRESHOLD_MM,
            "minutes": minutes, "rate_hz": rate_hz, "seeds": list(seeds),
            "beta_mm_s_N": beta, "lambda_N": None if lambda_N is None else [float(v) for v in np.ravel(lambda_N)],
            "telemetry_every_ticks": TELEMETRY_EVERY, "cases": results, "passed": all(c["passed"] for c in results),
            "jobs": jobs, "robot_seconds": robot_seconds, "wall_seconds": wall,
            "sitl_realtime_factor": statistics.median(r["realtime_factor"] for r in runs),
            "machine": machine_info()}


def format_row(case_name: str, r: dict) -> str:
    first = "-" if r["first_over_threshold_s"] is None else f"{r['first_over_threshold_s']:.2f}"
    limit = "no" if not r["travel_limit_reached"] else f"at {r['first_at_travel_limit_s']:.2f} s"
    faults = ",".join(r["faults_seen"]) or "-"
    f_ext = " ".join(f"{v:+.2f}" for v in r["final_f_ext_N"])
    return (f"{case_name:<16} {r['seed']:>4} {r['max_excursion_mm']:>9.3f} {r['max_excursion_cable']:>5} {first:>12} "
            f"{limit:>12} {faults:>14} {f_ext:>20} {r['wall_seconds']:>7.1f}")


HEADER = (f"{'case':<16} {'seed':>4} {'max [mm]':>9} {'cable':>5} {'> 0.5 mm [s]':>12} {'travel limit':>12} "
          f"{'faults':>14} {'final F_ext [N]':>20} {'wall [s]':>7}")


def format_summary(c: dict) -> str:
    verdict = "pass" if c["passed"] else "FAIL"
    return (f"{c['name']:<16} median {c['median_max_excursion_mm']:.3f} mm, worst {c['worst_max_excursion_mm']:.3f} mm "
            f"(seed {c['worst_seed']}); over {THRESHOLD_MM} mm: {len(c['seeds_over_threshold'])} of {len(c['seeds'])} "
            f"seeds; travel limit: {len(c['seeds_at_travel_limit'])}; {verdict}")
