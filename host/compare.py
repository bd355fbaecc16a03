"""`host compare`: the paper's Table I on our data, plus baselines it lacked and the sensor's noise floor."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

from host.train import KG, Dataset, TrainConfig, train


@dataclass(frozen=True)
class Row:
    name: str
    arch: str
    hidden: int
    seq: int
    epochs: int  # chosen so each row trains in a few minutes on one core with 6 h of data
    source: str  # "paper" or "added"


COMPARE_BATCH = 64  # streams per batch; the README's table was made with it

ROWS = (
    Row("LSTM-32", "lstm", 32, 100, 40, "paper"), Row("LSTM-32", "lstm", 32, 200, 40, "paper"),
    Row("LSTM-64", "lstm", 64, 100, 40, "paper"), Row("LSTM-64", "lstm", 64, 200, 40, "paper"),
    Row("CNN-32", "cnn", 32, 100, 8, "paper"), Row("CNN-32", "cnn", 32, 200, 8, "paper"),
    Row("CNN-64", "cnn", 64, 100, 6, "paper"), Row("CNN-64", "cnn", 64, 200, 6, "paper"),
    Row("MLP, current command only", "mlp", 64, 200, 8, "added"),
    Row("history-window MLP", "window-mlp", 64, 200, 15, "added"),
    Row("GRU-64", "gru", 64, 200, 20, "added"),
)


def noise_floor(data: Dataset) -> dict | None:
    """The perfect predictor's error from the simulator's sensor model, when the recording came from it."""
    if data.robot_config is None:
        return None
    from host.sim import SimulatedRobot
    from host.sim.config import config_from_document

    floor = SimulatedRobot(config_from_document(data.robot_config)).noise_floor()
    return {"name": "noise floor (perfect internal-tension predictor)", "mae_N": floor["mae_N"],
            "mae_kg": floor["mae_N"] / KG, "rmse_N": floor["rmse_N"], "source": "physical limit"}


def run_compare(data: Dataset, workdir: Path, epochs_scale: float = 1.0, only: list[str] | None = None,
                seed: int = 0, threads: int = 1, progress: bool = True) -> dict:
    rows = []
    for row in ROWS:
        label = f"{row.name} (seq {row.seq})" if row.arch != "mlp" else row.name
        if only and not any(o.lower() in label.lower() for o in only):
            continue
        cfg = TrainConfig(arch=row.arch, hidden=row.hidden, seq=row.seq, epochs=max(1, round(row.epochs * epochs_scale)),
                          batch=COMPARE_BATCH, seed=seed, threads=threads, ema=0.0,
                          state_noise=0.0)  # Table I was measured without EMA or state noise
        started = time.perf_counter()
        file = train(cfg, data, workdir / f"{row.arch}-{row.hidden}-{row.seq}", progress=progress)
        v = file["validation"]
        rows.append({"name": row.name, "label": label, "arch": row.arch, "hidden": row.hidden, "seq": row.seq,
                     "source": row.source, "epochs": cfg.epochs,
                     "mae_kg": v["streaming"]["mae_kg"], "mae_N": v["streaming"]["mae_N"],
                     "rmse_N": v["streaming"]["rmse_N"], "windowed_mae_N": v["windowed"]["mae_N"],
                     "train_seconds": time.perf_counter() - started, "parameters": file["parameters"]})
    return {"data": data.identity, "rows": rows, "noise_floor": noise_floor(data),
            "paper_table_I_kg": {"LSTM-32": [0.304, 0.282], "LSTM-64": [0.300, 0.258], "CNN-32": [0.287, 0.295],
                                 "CNN-64": [0.304, 0.270]}}


def markdown_table(result: dict) -> str:
    lines = ["| model | seq | MAE (kg) | MAE (N) | RMSE (N) | windowed MAE (N) | train time (s) | parameters |",
             "|---|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        seq = "—" if r["arch"] == "mlp" else str(r["seq"])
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
