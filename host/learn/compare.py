"""`host compare`: the paper's Table I on our data, plus baselines it lacked and the sensor's noise floor."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

from host.learn.train import KG, Dataset, TrainConfig, train


@dataclass(frozen=True)
class Row:
    name: str
    arch: str
    hidden: int
    seq: int
    epochs: int  # on REFERENCE_SECONDS of data; chosen so each row trains in a few minutes on one core
    source: str  # "paper" or "added"
    play: bool = False  # the commands' play operators as extra inputs (host.learn.hysteresis.PLAY_WIDTHS_MM)


# seconds per epoch of each row on REFERENCE_SECONDS, one core (docs/training.md's table / epochs): parallel jobs
# start costliest first, so the CNNs do not finish alone at the end
SECONDS_PER_EPOCH = {("lstm", 32, 100): 3.0, ("lstm", 32, 200): 2.4, ("lstm", 64, 100): 4.1, ("lstm", 64, 200): 5.7,
                     ("cnn", 32, 100): 39.0, ("cnn", 32, 200): 42.0, ("cnn", 64, 100): 65.0, ("cnn", 64, 200): 67.0,
                     ("mlp", 64, 200): 1.8, ("window-mlp", 64, 200): 13.0, ("gru", 64, 200): 9.3}
COMPARE_BATCH = 64  # streams per batch; the README's table was made with it
# the recording length the rows' epochs were chosen for: on another length each row keeps its number of weight
# updates (epochs x length), not its number of epochs, so a 1 h recording is not trained six times less
REFERENCE_SECONDS = 6 * 3600.0

ROWS = (
    Row("LSTM-32", "lstm", 32, 100, 40, "paper"), Row("LSTM-32", "lstm", 32, 200, 40, "paper"),
    Row("LSTM-64", "lstm", 64, 100, 40, "paper"), Row("LSTM-64", "lstm", 64, 200, 40, "paper"),
    Row("CNN-32", "cnn", 32, 100, 8, "paper"), Row("CNN-32", "cnn", 32, 200, 8, "paper"),
    Row("CNN-64", "cnn", 64, 100, 6, "paper"), Row("CNN-64", "cnn", 64, 200, 6, "paper"),
    Row("MLP, current command only", "mlp", 64, 200, 8, "added"),
    Row("history-window MLP", "window-mlp", 64, 200, 15, "added"),
    Row("GRU-64", "gru", 64, 200, 20, "added"),
    Row("LSTM-64 + play inputs", "lstm", 64, 200, 40, "added", play=True),
    Row("Prandtl–Ishlinskii (play operators, least squares)", "pi", 0, 0, 1, "added"),
)


def epochs_for(row: Row, data: Dataset, epochs_scale: float = 1.0) -> int:
    """The row's epochs for this recording: as many weight updates as its recipe gets on REFERENCE_SECONDS."""
    seconds = data.identity["rows"] / data.identity["rate_hz"]
    return max(1, round(row.epochs * epochs_scale * REFERENCE_SECONDS / max(seconds, 1.0)))


def noise_floor(data: Dataset) -> dict | None:
    """The error of a perfect predictor: what the plant measured while collecting (each run's mean
    |tension - tension_clean|, see host.plant), weighted by its ticks; None when the plant could not say.

    Recordings of the built-in simulator made before the collector measured it get the simulator's analytic floor
    from its own configuration; no other plant is ever rebuilt as the simulator."""
    measured = [r["noise_floor"] for r in data.meta.get("runs", []) if r.get("noise_floor", {}).get("ticks")]
    if measured:
        ticks = sum(m["ticks"] for m in measured)
        mae = sum(m["mae_N"] * m["ticks"] for m in measured) / ticks
        rmse = (sum(m["rmse_N"] ** 2 * m["ticks"] for m in measured) / ticks) ** 0.5
        source = "measured by the plant"
    elif (data.meta.get("plant") or {}).get("plant") == "simulator" and data.robot_config is not None:
        from host.sim import SimulatedRobot
        from host.sim.config import config_from_document

        floor = SimulatedRobot(config_from_document(data.robot_config)).noise_floor()
        mae, rmse, source = floor["mae_N"], floor["rmse_N"], "the simulator's sensor model"
    else:
        return None
    return {"name": "noise floor (perfect internal-tension predictor)", "mae_N": mae, "mae_kg": mae / KG,
            "rmse_N": rmse, "source": source}


def row_label(row: Row) -> str:
    return f"{row.name} (seq {row.seq})" if row.arch not in ("mlp", "pi") else row.name


def selects(word: str, row: Row) -> bool:
    """Whether `host compare --only WORD` picks `row`: WORD is, ignoring case, the row's label ("LSTM-64 (seq 200)"),
    its name ("LSTM-64": both seqs) or its architecture ("mlp", "window-mlp", "lstm"); whole, never a part of one,
    so MLP is not also the history-window MLP."""
    return word.strip().lower() in {row_label(row).lower(), row.name.lower(), row.arch}


def row_file(row: Row) -> str:
    """The name of a row's model file in the work folder: one per row (the play row is an LSTM-64/200 too)."""
    return f"{row.arch}-{row.hidden}-{row.seq}" + ("-play" if row.play else "")


def row_config(row: Row, data: Dataset, epochs_scale: float = 1.0, seed: int = 0, threads: int = 1) -> TrainConfig:
    """The training recipe of one row on this recording."""
    from host.learn.hysteresis import PLAY_WIDTHS_MM

    return TrainConfig(arch=row.arch, hidden=row.hidden, seq=row.seq, epochs=epochs_for(row, data, epochs_scale),
                       batch=COMPARE_BATCH, seed=seed, threads=threads, ema=0.0,
                       state_noise=0.0,  # Table I was measured without EMA or state noise
                       play_widths_mm=PLAY_WIDTHS_MM if row.play else ())


def train_row(job: tuple[Row, TrainConfig, Path | None], data: Dataset, progress: bool = False) -> dict:
    """Train one row, give its line of the table. `job` is (row, its config, the model file or None for a scratch
    one): a function of its arguments alone, so a Ray worker runs it as this process does."""
    import tempfile

    row, cfg, out = job
    started = time.perf_counter()
    if row.arch == "pi":
        return pi_row(row, data)
    with tempfile.TemporaryDirectory() as tmp:
        file = train(cfg, data, out or Path(tmp) / "row", progress=progress)
    v = file["validation"]
    return {"name": row.name, "label": row_label(row), "arch": row.arch, "hidden": row.hidden, "seq": row.seq,
            "source": row.source, "epochs": cfg.epochs,
            "mae_kg": v["streaming"]["mae_kg"], "mae_N": v["streaming"]["mae_N"],
            "rmse_N": v["streaming"]["rmse_N"], "windowed_mae_N": v["windowed"]["mae_N"],
            "train_seconds": time.perf_counter() - started, "parameters": file["parameters"]}


def pi_row(row: Row, data: Dataset) -> dict:
    """The Prandtl–Ishlinskii baseline's line: fitted on the training block, scored streaming on the validation
    block as the other rows are (its operators start at each stretch's first command, WARMUP ticks unscored)."""
    import numpy as np

    from host.learn.dataset import WARMUP, errors
    from host.learn.hysteresis import PrandtlIshlinskii

    started = time.perf_counter()
    pi = PrandtlIshlinskii()
    pi.fit(np.concatenate([data.commands[a:b] for a, b in data.train]),
           np.concatenate([np.full(b - a, k) for k, (a, b) in enumerate(data.train)]),
           np.concatenate([data.tension[a:b] for a, b in data.train]))
    preds, trues = [], []
    for a, b in data.validation:
        if b - a > WARMUP:
            # one run per stretch: its operators restart at its first command
            preds.append(pi.predict(data.commands[a:b], np.zeros(b - a, np.int64))[WARMUP:])
            trues.append(data.tension[a + WARMUP:b])
    e = errors(np.concatenate(preds), np.concatenate(trues))
    return {"name": row.name, "label": row_label(row), "arch": row.arch, "hidden": row.hidden, "seq": row.seq,
            "source": row.source, "epochs": 0, "mae_kg": e["mae_kg"], "mae_N": e["mae_N"], "rmse_N": e["rmse_N"],
            "windowed_mae_N": e["mae_N"], "train_seconds": time.perf_counter() - started,
            "parameters": pi.parameters}


def run_compare(data: Dataset, workdir: Path, epochs_scale: float = 1.0, only: list[str] | None = None,
                seed: int = 0, threads: int = 1, progress: bool = True, engine=None, on_row=None) -> dict:
    """Train the rows one after another here, or as parallel jobs of `engine` (a host.cluster Engine, costliest
    first; `on_row(row)` sees each as it finishes). Each row uses `threads` torch threads either way, so the same
    seed gives the same numbers."""
    jobs = [(row, row_config(row, data, epochs_scale, seed, threads), workdir / row_file(row))
            for row in ROWS if not only or any(selects(o, row) for o in only)]
    if engine is None:
        rows = [train_row(job, data, progress) for job in jobs]
    else:
        rows = engine.map(train_row, [(row, cfg, None) for row, cfg, _ in jobs], shared=data, cpus=max(1, threads),
                          cost=lambda job: job[1].epochs * SECONDS_PER_EPOCH.get((job[0].arch, job[0].hidden,
                                                                                   job[0].seq), 5.0),
                          on_result=None if on_row is None else lambda _, row: on_row(row))
    return {"data": data.identity, "rows": rows, "noise_floor": noise_floor(data),
            "paper_table_I_kg": {"LSTM-32": [0.304, 0.282], "LSTM-64": [0.300, 0.258], "CNN-32": [0.287, 0.295],
                                 "CNN-64": [0.304, 0.270]}}


def markdown_table(result: dict) -> str:
    lines = ["| model | seq | MAE (kg) | MAE (N) | RMSE (N) | windowed MAE (N) | train time (s) | parameters |",
             "|---|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        seq = "—" if r["arch"] in ("mlp", "pi") else str(r["seq"])
        lines.append(f"| {r['name']} | {seq} | {r['mae_kg']:.4f} | {r['mae_N']:.3f} | {r['rmse_N']:.3f} | "
                     f"{r['windowed_mae_N']:.3f} | {r['train_seconds']:.0f} | {r['parameters']} |")
    f = result.get("noise_floor")
    if f:
        lines.append(f"| {f['name']} | — | {f['mae_kg']:.4f} | {f['mae_N']:.3f} | {f['rmse_N']:.3f} | — | — | — |")
    return "\n".join(lines)


def write_outputs(result: dict, json_path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(result, indent=1) + "\n")
    png = json_path.with_suffix(".png")
    rows = result["rows"]
    fig, ax = plt.subplots(figsize=(8, 0.4 * len(rows) + 1.5), constrained_layout=True)
    labels = [r["label"] for r in rows]
    ax.barh(labels, [r["mae_N"] for r in rows], color=["C0" if r["source"] == "paper" else "C1" for r in rows])
    if result.get("noise_floor"):
        ax.axvline(result["noise_floor"]["mae_N"], color="k", ls="--", label="noise floor")
        ax.legend()
    ax.invert_yaxis()
    ax.set_xlabel("validation MAE, streaming [N]")
    ax.set_title("tension prediction error (blue: paper's models, orange: added)", fontsize=9)
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png
