"""The activation ranges a trained float LSTM reaches on recorded commands: what its fixed-point formats are sized by.

They are measured here, on the float side, when training ends, and stored in the model file; host.fixedpoint.quantize
reads them back to choose the cell-state and FC-activation formats.
"""

from __future__ import annotations

import numpy as np

from host.learn.dataset import DataError, Dataset


def float_parts(model) -> dict:
    """The float parameters of a RecurrentPredictor(LSTM) as NumPy float64."""
    if getattr(model, "cell", None) != "lstm":
        raise DataError("only LSTM models can be exported to the firmware")
    p = {k: v.detach().cpu().numpy().astype(np.float64) for k, v in model.state_dict().items()}
    return {"w_ih": p["rnn.weight_ih_l0"], "w_hh": p["rnn.weight_hh_l0"],
            "b": p["rnn.bias_ih_l0"] + p["rnn.bias_hh_l0"],
            "fc1_w": p["head.0.weight"], "fc1_b": p["head.0.bias"], "fc2_w": p["head.2.weight"], "fc2_b": p["head.2.bias"]}


def float_ranges(parts: dict, x: np.ndarray) -> dict:
    """Largest |cell state| and FC-32 activation of the float model streaming normalised commands x (B, T, 3)."""
    n = parts["w_hh"].shape[1]
    h = np.zeros((x.shape[0], n))
    c = np.zeros_like(h)
    sig = lambda v: 1.0 / (1.0 + np.exp(-v))  # noqa: E731
    c_max = a_max = 0.0
    for t in range(x.shape[1]):
        z = x[:, t] @ parts["w_ih"].T + h @ parts["w_hh"].T + parts["b"]
        c = sig(z[:, n:2 * n]) * c + sig(z[:, :n]) * np.tanh(z[:, 2 * n:3 * n])
        h = sig(z[:, 3 * n:]) * np.tanh(c)
        a = np.maximum(h @ parts["fc1_w"].T + parts["fc1_b"], 0)
        c_max, a_max = max(c_max, float(np.abs(c).max())), max(a_max, float(a.max()))
    return {"cell_max": c_max, "head_max": a_max}


CALIBRATION_TICKS = 8000  # the length of each calibration stream: the cell states' slow growth needs this long


def can_calibrate(data: Dataset, length: int = CALIBRATION_TICKS) -> bool:
    """Whether some training range is long enough for one calibration stream (checked before training starts)."""
    return any(b - a >= length for a, b in data.train)


def calibration_commands(data: Dataset, streams: int = 16, length: int = CALIBRATION_TICKS) -> np.ndarray:
    """Normalised training commands (B, T, 3) for the activation ranges: spread over the whole training block."""
    x, _ = data.normalise()
    starts = [s for a, b in data.train for s in range(a, b - length + 1, length)]
    if not starts:
        raise DataError(f"the training block holds no stretch of {length} ticks to calibrate the quantized model "
                        "on; give host export-weights --data a longer recording of the same robot")
    starts = [starts[i] for i in np.linspace(0, len(starts) - 1, min(streams, len(starts))).astype(int)]
    return np.stack([x[s:s + length] for s in starts]).astype(np.float64)
