"""`host sweep`: a grid or random search over training recipes as Ray Tune trials, one table row per trial."""

from __future__ import annotations

import itertools
import json
import logging
import math
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from host.cluster.engine import Engine, need_ray

# what a sweep searches over, in TrainConfig's names ("batch" is the number of parallel training streams)
DIMENSIONS = ("arch", "hidden", "seq", "lr", "batch", "seed")
INTEGER = {"hidden", "seq", "batch", "seed"}
ARCHS = ("lstm", "gru", "cnn", "mlp", "window-mlp")
METRICS = ("mae_N", "mae_kg", "rmse_N", "windowed_mae_N", "parameters", "train_seconds", "epochs")


class SweepError(ValueError):
    """A search space that cannot be searched; the message names the dimension."""


class SweepStopped(SweepError):
    """A sweep that ended before every trial finished: interrupted (Ctrl-C) or a trial failed. `result` holds the
    finished trials' rows (run_sweep's dict, `best` None when none finished), `total` the trials asked for, `cause`
    a failed trial's own exception (None when interrupted)."""

    def __init__(self, message: str, result: dict, total: int, cause: BaseException | None = None):
        super().__init__(message)
        self.result, self.total, self.cause = result, total, cause


def flag(dim: str) -> str:
    """The command-line option of a dimension ("seed" is typed as --seeds)."""
    return "--seeds" if dim == "seed" else f"--{dim}"


@dataclass(frozen=True)
class Range:
    """A log-uniform range LO:HI for random search (integers for hidden, seq and batch)."""

    low: float
    high: float


def parse_values(dim: str, text: str) -> list | Range:
    """A dimension's values as typed: a comma list ("32,64", "lstm,gru") or, for a number, a range "LO:HI"."""
    text = text.strip()
    if dim == "arch":
        values = [v.strip() for v in text.split(",") if v.strip()]
        bad = [v for v in values if v not in ARCHS]
        if bad or not values:
            raise SweepError(f"--arch: '{text}' is not a list of {', '.join(ARCHS)}")
        return values
    kind = int if dim in INTEGER else float
    try:
        if ":" in text:
            low, high = (kind(v) for v in text.split(":"))
            if not (math.isfinite(low) and math.isfinite(high) and 0 < low <= high):
                raise ValueError
            return Range(low, high)
        values = [kind(v) for v in text.split(",")]
    except ValueError:
        raise SweepError(f"{flag(dim)}: '{text}' is not a comma list of {kind.__name__}s or a range LO:HI "
                         "with 0 < LO <= HI") from None
    if dim != "seed" and not all(math.isfinite(v) and v > 0 for v in values):  # nan, inf: no recipe
        raise SweepError(f"{flag(dim)}: every value must be a finite number > 0, not '{text}'")
    return values


@dataclass
class Space:
    """Per dimension its values (a list) or a Range; `samples` None is a grid search, else a random one."""

    values: dict
    samples: int | None = None
    search_seed: int = 0

    def __post_init__(self):
        unknown = set(self.values) - set(DIMENSIONS)
        if unknown:
            raise SweepError(f"unknown sweep dimension(s) {sorted(unknown)}; dimensions are {', '.join(DIMENSIONS)}")
        ranges = [d for d, v in self.values.items() if isinstance(v, Range)]
        if ranges and self.samples is None:
            raise SweepError(f"a range ({', '.join('--' + d for d in ranges)}) needs a random search: give --samples N")
        if self.samples is not None and self.samples < 1:
            raise SweepError("--samples must be at least 1")
        if isinstance(self.values.get("seed"), Range):
            raise SweepError("--seeds: give the seeds as a comma list; every point is trained with each")

    def grid(self) -> list[dict]:
        """Every point of a grid search, the last dimension varying fastest."""
        dims = [d for d in DIMENSIONS if d in self.values]
        return [dict(zip(dims, combo, strict=True)) for combo in itertools.product(*(self.values[d] for d in dims))]

    def size(self) -> int:
        """How many trials: the grid's points, or the random draws times the seeds."""
        return self.samples * len(self.values.get("seed", [0])) if self.samples is not None else len(self.grid())

    def param_space(self) -> dict:
        """The space in Ray Tune's terms: grid_search for a grid, choice / log-uniform draws for a random search,
        whose every draw is trained with each seed (a grid over the seeds, the draw held constant across it)."""
        from ray import tune

        if self.samples is None:
            return {d: tune.grid_search(list(v)) for d, v in self.values.items()}
        out = {}
        for d, v in self.values.items():
            if d == "seed":
                out[d] = tune.grid_search(list(v))
            elif not isinstance(v, Range):
                out[d] = tune.choice(list(v))
            elif d in INTEGER:
                out[d] = tune.lograndint(int(v.low), int(v.high) + 1)  # HI included
            else:
                out[d] = tune.loguniform(v.low, v.high)
        return out

    def as_dict(self) -> dict:
        return {"search": "grid" if self.samples is None else "random", "samples": self.size(),
                "search_seed": self.search_seed,
                "values": {d: (v if not isinstance(v, Range) else {"log_uniform": [v.low, v.high]})
                           for d, v in self.values.items()}}


def trial(config: dict, data, recipe: dict) -> None:
    """One Tune trial: train the recipe with this point's values, reporting the quick validation error every epoch
    and the model file's errors at the end."""
    from ray import tune

    from host.learn.train import TrainConfig, train

    cfg = TrainConfig(**{**recipe, **config})
    began = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        file = train(cfg, data, Path(tmp) / "trial", progress=False,
                     on_epoch=lambda e, val, _: tune.report({"epoch": e, "val_mae_N": val}) if e < cfg.epochs else None)
    tune.report({"epoch": cfg.epochs, "val_mae_N": file["history"][-1]["val_mae_N"], **row_metrics(file, began)})


def row_metrics(file: dict, began: float) -> dict:
    v = file["validation"]
    return {"mae_N": v["streaming"]["mae_N"], "mae_kg": v["streaming"]["mae_kg"], "rmse_N": v["streaming"]["rmse_N"],
            "windowed_mae_N": v["windowed"]["mae_N"], "parameters": file["parameters"],
            "train_seconds": time.perf_counter() - began, "epochs": file["config"]["epochs"]}


def run_sweep(data, space: Space, recipe: dict, out: Path, engine: Engine, threads: int = 1,
              on_trial=None) -> dict:
    """Every point of `space` trained with `recipe` (TrainConfig fields not searched) as a Tune trial of `threads`
    CPUs; Tune's own records (per-epoch curves for TensorBoard) go under OUT/tune. Rows in the grid's order, or the
    random search's draw order."""
    need_ray("host sweep")
    from ray import tune
    from ray.tune.search.basic_variant import BasicVariantGenerator

    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")  # Tune's own console table off: on_trial reports instead
    recipe = {**recipe, "threads": threads}
    clash = set(recipe) & set(space.values)
    if clash:
        raise SweepError(f"{sorted(clash)} are both searched and fixed")
    engine.check_cpus(threads)  # a trial needing more CPUs than a node has would wait for one forever
    out = Path(out).resolve()
    total = space.size()
    finished: list[dict] = []  # what each finished trial reported, should fit() itself be interrupted
    callbacks = [_Reporter(on_trial, total, finished)]
    tuner = tune.Tuner(
        tune.with_resources(tune.with_parameters(trial, data=data, recipe=recipe), {"cpu": threads}),
        param_space=space.param_space(),
        tune_config=tune.TuneConfig(num_samples=space.samples or 1,
                                    search_alg=BasicVariantGenerator(random_state=space.search_seed,
                                                                     constant_grid_search=True,
                                                                     max_concurrent=max(1, engine.slots() // threads)),
                                    reuse_actors=True),
        run_config=tune.RunConfig(storage_path=str(out), name="tune", verbose=0, callbacks=callbacks))
    tune_log = logging.getLogger("ray.tune")
    level = tune_log.level
    tune_log.setLevel(logging.CRITICAL)  # a failed trial's traceback: raised below as the trial's own exception
    try:
        results = [(r.config, r.metrics or {}, r.error) for r in tuner.fit()]
    except KeyboardInterrupt:  # a second Ctrl-C: fit() gave up on stopping Tune gracefully
        results = [(config, metrics, None) for config, metrics in finished]
    finally:
        tune_log.setLevel(level)
    # a trial that never reported mae_N did not finish: Tune stopped it (Ctrl-C, which Tune catches) or it failed
    done = [(config, metrics) for config, metrics, error in results if error is None and "mae_N" in metrics]
    rows = []
    for config, metrics in sorted(done, key=lambda cm: cm[1]["trial_id"][-5:]):  # Tune numbers its trials as it makes them
        rows.append({**{d: config[d] for d in DIMENSIONS if d in config}, **{m: metrics[m] for m in METRICS}})
    if space.samples is None:  # the grid's own order, whichever order Tune made them in
        index = {json.dumps(p, sort_keys=True): k for k, p in enumerate(space.grid())}
        rows.sort(key=lambda row: index[json.dumps({d: row[d] for d in space.values}, sort_keys=True)])
    best = min(rows, key=lambda row: row["mae_N"]) if rows else None
    result = {"data": data.identity, "space": space.as_dict(), "recipe": recipe, "rows": rows, "best": best,
              "tune_dir": str(out / "tune")}
    failed = [(config, error) for config, _, error in results if error is not None]
    failed = [(config, getattr(error, "cause", None) or error) for config, error in failed]
    failed = [(config, cause) for config, cause in failed if not isinstance(cause, KeyboardInterrupt)]
    if failed:
        config, cause = failed[0]
        point = ", ".join(f"{d} {config[d]}" for d in DIMENSIONS if d in config)
        result["interrupted"] = f"a trial failed after {len(rows)} of {total} trials"
        raise SweepStopped(f"trial ({point}) failed: {type(cause).__name__}: {_first_line(cause)}", result, total,
                           cause)
    if len(rows) < total:
        result["interrupted"] = f"interrupted after {len(rows)} of {total} trials"
        raise SweepStopped(result["interrupted"], result, total)
    return result


def _first_line(exc: BaseException) -> str:
    return (str(exc).strip().splitlines() or [""])[0]


class _Reporter:
    """A Tune callback that hands each finished trial's row to `on_trial(done, total, config, metrics)`."""

    def __new__(cls, on_trial, total, finished: list):
        from ray.tune import Callback

        class Reporter(Callback):
            done = 0

            def on_trial_complete(self, iteration, trials, trial, **info):
                Reporter.done += 1
                if "mae_N" in (trial.last_result or {}):
                    finished.append((trial.config, trial.last_result))
                if on_trial:
                    on_trial(Reporter.done, total, trial.config, trial.last_result)

            def on_trial_error(self, iteration, trials, trial, **info):
                Reporter.done += 1
                if on_trial:
                    on_trial(Reporter.done, total, trial.config, None)

        return Reporter()


def markdown_table(result: dict) -> str:
    dims = [d for d in DIMENSIONS if d in result["space"]["values"]]
    lines = ["| " + " | ".join(dims) + " | MAE (N) | RMSE (N) | windowed MAE (N) | train time (s) | parameters |",
             "|" + "---|" * (len(dims) + 5)]
    for r in result["rows"]:
        cells = [f"{r[d]:.3g}" if isinstance(r[d], float) else str(r[d]) for d in dims]
        lines.append("| " + " | ".join(cells) + f" | {r['mae_N']:.3f} | {r['rmse_N']:.3f} | "
                     f"{r['windowed_mae_N']:.3f} | {r['train_seconds']:.0f} | {r['parameters']} |")
    return "\n".join(lines)


def write_outputs(result: dict, out: Path) -> list[Path]:
    """OUT/sweep.json (everything) and OUT/sweep.csv (one line per trial)."""
    import csv

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "sweep.json").write_text(json.dumps(result, indent=1) + "\n")
    keys = list(result["rows"][0]) if result["rows"] else [*DIMENSIONS, *METRICS]
    with (out / "sweep.csv").open("w", newline="") as fh:
        writer = csv.DictWriter(fh, keys)
        writer.writeheader()
        writer.writerows(result["rows"])
    return [out / "sweep.json", out / "sweep.csv"]
