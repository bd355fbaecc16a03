"""`host bench sweep`: the compare rows serially and as Ray jobs, their wall times, the speed-up, and that the rows agree."""

from __future__ import annotations

import os
import statistics
import tempfile
import time
from pathlib import Path

from host.cluster.engine import Engine, need_ray

# what must agree between the serial and the parallel table (train_seconds is the one column that may not)
COMPARED = ("label", "epochs", "mae_N", "rmse_N", "windowed_mae_N", "parameters")


def same_rows(a: list[dict], b: list[dict]) -> bool:
    return [{k: r[k] for k in COMPARED} for r in a] == [{k: r[k] for k in COMPARED} for r in b]


def bench_sweep(data_path, workers: int = 2, epochs_scale: float = 0.02, repeat: int = 3, seed: int = 0,
                only: list[str] | None = None, address: str | None = None, progress=None) -> dict:
    """`repeat` pairs of runs of `host compare`'s rows on a recording: one serial in this process, one on Ray with
    `workers` one-thread jobs, Ray's start included (what a user waits for). Medians of the walls, and the median of
    each pair's ratio, which a machine whose other load comes and goes disturbs less."""
    from host.bench import machine_info
    from host.learn.compare import run_compare
    from host.learn.train import load_dataset

    need_ray("host bench sweep")
    data = load_dataset(data_path)
    serial, parallel, starts, ratios, loads, identical = [], [], [], [], [], True
    for k in range(repeat):
        loads.append(os.getloadavg()[0])
        with tempfile.TemporaryDirectory() as tmp:
            began = time.perf_counter()
            ref = run_compare(data, Path(tmp), epochs_scale=epochs_scale, only=only, seed=seed, progress=False)
            serial.append(time.perf_counter() - began)
        with tempfile.TemporaryDirectory() as tmp:
            began = time.perf_counter()
            with Engine(workers=workers, address=address) as engine:
                got = run_compare(data, Path(tmp), epochs_scale=epochs_scale, only=only, seed=seed, progress=False,
                                  engine=engine)
            parallel.append(time.perf_counter() - began)
            starts.append(engine.started_seconds)
        ratios.append(serial[-1] / parallel[-1])
        identical = identical and same_rows(ref["rows"], got["rows"])
        if progress:
            progress(k + 1, repeat, serial[-1], parallel[-1])
    s, p, start = statistics.median(serial), statistics.median(parallel), statistics.median(starts)
    return {"benchmark": "sweep", "workers": workers, "address": address, "jobs": len(ref["rows"]),
            "epochs_scale": epochs_scale, "rows": data.identity["rows"], "repeat": repeat,
            "serial_seconds": s, "parallel_seconds": p, "speedup": s / p, "speedup_median_of_pairs": statistics.median(ratios),
            "ray_start_seconds": start, "speedup_without_start": s / max(p - start, 1e-9),
            "serial_seconds_all": serial, "parallel_seconds_all": parallel, "ray_start_seconds_all": starts,
            "load_average_at_start": loads, "rows_identical": identical,
            "job_seconds_serial": sum(r["train_seconds"] for r in ref["rows"]), "machine": machine_info()}


SWEEP_TABLE = [
    ("jobs", "trainings (compare rows)", "d"),
    ("serial_seconds", "serial, median [s]", ".1f"),
    ("parallel_seconds", "on Ray, median [s]", ".1f"),
    ("ray_start_seconds", "of which Ray's start [s]", ".1f"),
    ("speedup", "speed-up", ".2f"),
    ("speedup_median_of_pairs", "speed-up, median of pairs", ".2f"),
    ("rows_identical", "rows identical to serial", ""),
]
