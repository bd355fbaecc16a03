"""Figures of predictions: recorded (black) and predicted (red) tension over time, as in the paper's Fig. 3."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from host.learn.train import WARMUP, Dataset, denormalise, errors, predict_streaming


def plot_predictions(model, file: dict, data: Dataset, out: Path, seconds: float = 60.0, start: float = 0.0) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    a, b = data.validation[0]
    rate = data.identity["rate_hz"]
    x, _ = data.normalise_with(file["norm"])  # the model's own statistics, whichever recording this is
    pred = denormalise(predict_streaming(model, x[a:b]), file["norm"])
    lo = WARMUP + int(start * rate)
    hi = min(len(pred), lo + int(seconds * rate))
    if hi <= lo:
        raise ValueError(f"the validation block is shorter than {start:g} s")
    t = np.arange(lo, hi) / rate
    fig, axes = plt.subplots(3, 1, figsize=(9, 6.5), sharex=True, constrained_layout=True)
    for i, ax in enumerate(axes):
        ax.plot(t, data.tension[a + lo:a + hi, i], color="k", lw=0.9, label="recorded")
        ax.plot(t, pred[lo:hi, i], color="r", lw=0.9, label="predicted (streaming)")
        ax.set_ylabel(f"cable {i + 1} [N]")
    axes[0].legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("time into the validation block [s]")
    shown = errors(pred[lo:hi], data.tension[a + lo:a + hi])
    axes[0].set_title(f"{file['arch']}-{file['hidden']} seq {file['seq']}: MAE {shown['mae_N']:.3f} N over this span, "
                      f"{file['validation']['streaming']['mae_N']:.3f} N over the validation block", fontsize=9)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    numbers = {"span_s": [float(t[0]), float(t[-1])], "span_errors": shown, "validation": file["validation"]}
    out.with_suffix(".json").write_text(json.dumps(numbers, indent=1) + "\n")
    return numbers
