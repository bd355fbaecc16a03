"""Calibrate and quantize a trained LSTM for the firmware, and measure what fixed point costs against float and a peer.

Weights become int16 with one power-of-two scale per output row (as many bits as the row's largest weight allows);
the cell-state and FC-activation formats come from the ranges the float model reaches on recorded commands.
The arithmetic itself is host.fixedpoint.spec's.
"""

from __future__ import annotations

import hashlib
import math
import warnings
from dataclasses import dataclass

import numpy as np
import torch

from host.fixedpoint import spec as fx
from host.learn.dataset import WARMUP, DataError, Dataset, errors
from host.learn.ranges import calibration_commands, float_parts, float_ranges  # noqa: F401  (export's calls)

MAX_WEIGHT_FRAC = 24  # beyond this a row's weights are so small that more bits buy nothing
# headroom over the calibrated maxima, for data that reach further than the calibration set: the int32 cell has
# bits to spare (4x costs nothing measurable); the int16 FC activations trade a bit of resolution for 2x
CELL_MARGIN = 4.0
HEAD_MARGIN = 2.0


def model_id(file: dict) -> bytes:
    """16 bytes naming a trained model: a hash of its parameters and normalisation."""
    h = hashlib.sha256()
    for name, tensor in sorted(file["state_dict"].items()):
        h.update(name.encode())
        h.update(tensor.detach().cpu().numpy().astype("<f4").tobytes())
    h.update(repr(sorted(file["norm"].items())).encode())
    return h.digest()[:16]


def _row_frac(w: np.ndarray) -> np.ndarray:
    """Fractional bits per row so the row's largest |weight| still fits int16."""
    biggest = np.abs(w).max(axis=1)
    frac = np.full(len(w), MAX_WEIGHT_FRAC)
    nz = biggest > 0
    frac[nz] = np.minimum(MAX_WEIGHT_FRAC, np.floor(np.log2(32767.0 / biggest[nz]))).astype(int)
    if np.any(frac < 0):
        raise DataError("a weight is larger than 32767 and cannot be quantized to int16")
    return frac


def _q(w: np.ndarray, frac: np.ndarray) -> np.ndarray:
    return np.clip(np.round(w * np.exp2(frac)[:, None]), -32767, 32767).astype(np.int64)


def _frac_for(maximum: float, margin: float, bits: int, lo: int, hi: int) -> int:
    """Fractional bits of a signed `bits`-bit integer that holds +-maximum x margin, within [lo, hi]."""
    if maximum <= 0:
        return hi
    return int(np.clip(math.floor(math.log2((2.0 ** (bits - 1) - 1) / (maximum * margin))), lo, hi))


def quantize(file: dict, model, ranges: dict, region: dict | None = None) -> fx.QuantizedLSTM:
    """The firmware's integer model for a trained model file and its calibrated activation ranges; `region` (a
    host.data.region dict, None for unbounded) is the training data's region the controller must stay in."""
    from host.data import region as R

    try:
        region_lo, region_hi = R.bounds_nm(region)
    except R.RegionError as exc:
        raise DataError(str(exc)) from None
    parts = float_parts(model)
    hidden = parts["w_hh"].shape[1]
    norm = file["norm"]
    cmd_mean_nm = np.asarray(norm["command_mean"]) * 1e6
    cmd_std_nm = np.asarray(norm["command_std"]) * 1e6
    ten_mean_mN = np.asarray(norm["tension_mean"]) * 1e3
    ten_std_mN = np.asarray(norm["tension_std"]) * 1e3

    w = np.concatenate([parts["w_ih"], parts["w_hh"]], axis=1)
    lstm_frac = _row_frac(w)
    cell_frac = _frac_for(ranges["cell_max"], CELL_MARGIN, 32, *fx.CELL_FRAC_RANGE)
    head_frac = _frac_for(ranges["head_max"], HEAD_MARGIN, 16, 0, fx.Q15)
    fc1_frac = _row_frac(parts["fc1_w"])
    fc2_frac = _row_frac(parts["fc2_w"])
    if np.any(fc2_frac + head_frac <= fx.Y_FRAC):
        raise DataError("the output layer's weights are too large for the Q16 output stage")
    inputs = [fx.multiplier(2.0 ** fx.X_FRAC / s) for s in cmd_std_nm]
    outputs = [fx.multiplier(s / 2.0 ** fx.Y_FRAC) for s in ten_std_mN]
    lam = np.round(np.asarray(file["deadband_N"]) * 1e3).astype(np.int64)
    extra = {**deadband_head(file.get("deadband") or {}, lam, head_frac), **tension_band(file.get("tension_band_N"))}
    return fx.QuantizedLSTM(
        hidden, cell_frac, head_frac, lam, model_id(file), int(round(file["data"].get("rate_hz", 100.0))),
        # the blob holds int32 nm (+-2147 mm, far past any cable); unbounded faces are exactly the int32 limits
        np.clip(region_lo, *fx.INT32), np.clip(region_hi, *fx.INT32),
        in_offset_nm=np.round(cmd_mean_nm), in_mult=[m for m, _ in inputs], in_shift=[s for _, s in inputs],
        w_ih=_q(parts["w_ih"], lstm_frac), w_hh=_q(parts["w_hh"], lstm_frac), lstm_frac=lstm_frac,
        lstm_bias=np.round(parts["b"] * np.exp2(lstm_frac + fx.Q15)),
        fc1_w=_q(parts["fc1_w"], fc1_frac), fc1_frac=fc1_frac,
        fc1_bias=np.round(parts["fc1_b"] * np.exp2(fc1_frac + fx.Q15)),
        fc2_w=_q(parts["fc2_w"], fc2_frac), fc2_frac=fc2_frac,
        fc2_bias=np.round(parts["fc2_b"] * np.exp2(fc2_frac + head_frac)),
        out_offset_mN=np.round(ten_mean_mN), out_mult=[m for m, _ in outputs], out_shift=[s for _, s in outputs],
        **extra)


def deadband_head(deadband: dict, lambda_mN: np.ndarray, head_frac: int) -> dict:
    """The blob's deadband head: a model file's calibrated head (host.learn.uncertainty, its weights already scaled by
    the conformal multiplier, in N per unit of FC-32 activation) as int16 rows giving mN, with its floor and ceiling;
    the fixed deadband lambda_mN (floor = ceiling) for a model whose deadband is fixed."""
    head = deadband.get("head")
    if deadband.get("method") != "uncertainty" or head is None:
        return fx.QuantizedLSTM.fixed_deadband(lambda_mN)
    w_mN = np.asarray(head["weight_N"], float) * 1e3  # (3, 32) mN per unit activation
    biggest = np.abs(w_mN).max(axis=1)
    # as many bits as the row's largest weight leaves in int16; a row of large weights may take fewer than the
    # activations' own, down to a shift of 1
    frac = np.where(biggest > 0, np.floor(np.log2(32767.0 / np.maximum(biggest, 1e-30))), MAX_WEIGHT_FRAC)
    shift = np.minimum(frac + head_frac, MAX_WEIGHT_FRAC + head_frac).astype(np.int64)
    if np.any(shift < 1):
        raise DataError("the deadband head's weights are too large for its int16 rows; give --deadband fixed")
    return {"lam_w": np.clip(np.round(w_mN * np.exp2(shift - head_frac)[:, None]), -32767, 32767).astype(np.int64),
            "lam_shift": shift,
            "lam_bias": np.round(np.asarray(head["bias_N"], float) * 1e3 * np.exp2(shift)),
            "lam_floor_mN": np.round(np.asarray(deadband["floor_N"]) * 1e3),
            "lam_ceil_mN": np.round(np.asarray(deadband["ceiling_N"]) * 1e3)}


def tension_band(band_N) -> dict:
    """The band guard's bounds (int32 mN per cable) from a model file's tension_band_N ((3, 2) N, or None: unbounded)."""
    if band_N is None:
        return {}
    band = np.round(np.asarray(band_N, float) * 1e3).astype(np.int64)
    return {"band_lo_mN": np.clip(band[:, 0], *fx.INT32), "band_hi_mN": np.clip(band[:, 1], *fx.INT32)}


# --------------------------------------------------------------------------- evaluation
@dataclass
class Pieces:
    """Validation stretches cut into equal parallel streams, each with WARMUP unscored steps of run-in."""

    commands_mm: np.ndarray  # (B, WARMUP + L, n) for n cables
    tension_N: np.ndarray  # (B, L, n), the scored part

    @property
    def points(self) -> int:
        return self.tension_N.shape[0] * self.tension_N.shape[1]


EVALUATION_STREAMS = 32
EVALUATION_MIN_TICKS = 100  # scored ticks per stream, after its warm-up


def check_validation_length(data: Dataset, streams: int = EVALUATION_STREAMS) -> None:
    """A DataError, before any work, when the validation block is too short to evaluate the quantized model on."""
    total = sum(b - a for a, b in data.validation)
    need = streams * (WARMUP + EVALUATION_MIN_TICKS)
    if total < need:
        raise DataError(f"the validation block ({total} ticks) is too short to evaluate the quantized model on: it "
                        f"needs {need} ticks ({streams} streams of {WARMUP} + {EVALUATION_MIN_TICKS}), so give --data a "
                        f"longer recording of the same robot, or --no-eval")


def validation_pieces(data: Dataset, streams: int = EVALUATION_STREAMS, limit: int | None = None) -> Pieces:
    total = sum(b - a for a, b in data.validation)
    if limit:
        total = min(total, limit)
    length = total // streams - WARMUP
    if length < EVALUATION_MIN_TICKS:
        raise DataError("the validation block is too short to evaluate the quantized model")
    cx, ty = [], []
    for a, b in data.validation:
        start = a
        while start + WARMUP + length <= b and len(cx) < streams:
            cx.append(data.commands[start:start + WARMUP + length])
            ty.append(data.tension[start + WARMUP:start + WARMUP + length])
            start += WARMUP + length
    if not cx:
        raise DataError("no validation stretch is long enough to evaluate the quantized model")
    return Pieces(np.stack(cx), np.stack(ty))


@torch.no_grad()
def float_predict(model, norm: dict, commands_mm: np.ndarray) -> np.ndarray:
    x = (commands_mm - np.asarray(norm["command_mean"])) / np.asarray(norm["command_std"])
    y, _ = model(torch.from_numpy(x.astype(np.float32)))
    return y.numpy() * np.asarray(norm["tension_std"]) + np.asarray(norm["tension_mean"])


def fixed_predict(q: fx.QuantizedLSTM, commands_mm: np.ndarray) -> np.ndarray:
    out, _ = q.run(np.round(commands_mm * 1e6).astype(np.int64))
    return out / 1e3


def peer_dynamic_int8(model):
    """PyTorch's own dynamic int8 quantization of the same model (int8 weights, float activations)."""
    from torch.ao.quantization import quantize_dynamic

    with warnings.catch_warnings():  # torch marks its eager quantization deprecated, yet it is the peer we compare to
        warnings.simplefilter("ignore")
        return quantize_dynamic(model, {torch.nn.LSTM, torch.nn.Linear}, dtype=torch.qint8)


def quantization_report(file: dict, model, q: fx.QuantizedLSTM, pieces: Pieces) -> dict:
    """Float, fixed-point and peer errors on the same validation streams, with the firmware's memory cost."""
    def scored(pred):
        n = pieces.tension_N.shape[-1]
        return errors(pred[:, WARMUP:].reshape(-1, n), pieces.tension_N.reshape(-1, n))

    fl = scored(float_predict(model, file["norm"], pieces.commands_mm))
    fixed = scored(fixed_predict(q, pieces.commands_mm))
    row = {"float": fl, "fixed": fixed, "fixed_over_float": fixed["mae_N"] / fl["mae_N"],
           "points": pieces.points, "cell_frac": q.cell_frac, "head_frac": q.head_frac}
    try:
        with warnings.catch_warnings():  # its forward pass warns of the deprecation too
            warnings.simplefilter("ignore")
            peer = scored(float_predict(peer_dynamic_int8(model), file["norm"], pieces.commands_mm))
        row["peer_torch_dynamic_int8"] = peer
        row["peer_over_float"] = peer["mae_N"] / fl["mae_N"]
    except (RuntimeError, NotImplementedError, AssertionError) as exc:  # no quantized engine on this CPU
        row["peer_torch_dynamic_int8"] = {"error": str(exc).splitlines()[0]}
    row.update(memory(q))
    return row


def memory(q: fx.QuantizedLSTM) -> dict:
    """Firmware bytes: int16 weights, int64 biases and small per-row tables in flash; LSTM state and scratch in RAM."""
    n = q.hidden
    weights = 2 * (q.w_ih.size + q.w_hh.size + q.fc1_w.size + q.fc2_w.size)
    biases = 8 * (q.lstm_bias.size + q.fc1_bias.size + q.fc2_bias.size)
    ram = 2 * n + 4 * n + 2 * (4 * n) + 2 * fx.HEAD  # h (int16), c (int32), gate pre-activations, FC-32 activations
    return {"weight_bytes": weights, "bias_bytes": biases, "ram_bytes": ram}
