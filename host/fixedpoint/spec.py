"""The firmware's integer arithmetic, specified in NumPy: filter, calibration, LSTM step, FC head, deadband law.

This module is the specification: the C++ core in firmware/lib/core matches it bit for bit (tests/test_firmware.py replays
recordings through the native build; tests/test_fixedpoint.py checks its look-up tables; tests/test_stm32.py the
Cortex-M4 image under QEMU).
Every function works on int64 NumPy arrays whose values stay inside the C++ types named in the comments; the LSTM
runs a batch of independent streams along axis 0, which the firmware never does, but which makes the reference cheap
to evaluate on a whole validation block.

Number formats (Qm.n: n fractional bits):
- cable positions: int32 nanometres; tensions: int32 millinewtons;
- filter state: int32 ADC counts in Q16 (12-bit ADC: at most 2^28);
- LSTM input: int16 Q3.12, the normalised command (clamped to +-8);
- gate pre-activations: int16 Q4.11; gate outputs and h: int16 Q0.15;
- cell state: int32 with cell_frac (15..24) fractional bits, set per model from its calibrated range. An int16 cell
  (the CMSIS-NN 16x8 choice) costs 6x the float error on our models: their memory cells integrate to |c| ~ 200;
- weights: int16 with a power-of-two scale per output row; biases int64 at the accumulator's scale;
- accumulators: int64 (on the Cortex-M4, SMLAL/SMLALD accumulate into 64 bits at no extra cost).
Rounding is always round-half-up of an arithmetic right shift: round_shift(v, s) = (v + 2^(s-1)) >> s.

The region guard (region_violation, region_guard) keeps the controller inside the cable-space polytope of
host.data.region that the model's training data covered: int64 sums of int32 nm, no rounding at all.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from host.data import region as _region

INPUTS = 3  # the default build's cable count (the paper's single segment); a build takes any of FIRMWARE_CABLES
OUTPUTS = 3
# The cable counts a firmware build can be made for (-DTC_CABLES=N, a compile-time size): the Cortex-M4 input pass
# takes them in groups of three, and the STM32 ports sample six gauges on two ADCs' injected groups
FIRMWARE_CABLES = range(1, 7)
HEAD = 32
SUPPORTED_HIDDEN = (32, 64)

X_FRAC = 12  # LSTM input, Q3.12
Z_FRAC = 11  # gate pre-activation, Q4.11: the forget gate needs pre-activations up to 16 (see SIGMOID_RANGE_LOG2)
Q15 = 15  # gate outputs, h, activations' unit
CELL_FRAC_RANGE = (15, 24)  # int32 cell state: from +-65536 at Q15 down to +-128 at Q24
LUT_BITS = 10  # 1024 segments per table; negative inputs by symmetry
# The sigmoid table reaches 16 because a forget gate saturated at sigma(8) = 0.99966 forgets within 30 s at 100 Hz,
# where the float cell remembers for minutes: that alone cost 12% in error. sigma(x) rounds to 1 in Q0.15 past 11.
SIGMOID_RANGE_LOG2 = 4
TANH_RANGE_LOG2 = 3  # tanh(x) rounds to 1 in Q0.15 past 5.5

FILTER_SHIFT = 8  # the card's y = 255/256 y + x/256
FILTER_FRAC = 16  # fractional bits kept in the filter state, so the 1/256 step does not truncate
ADC_MAX = (1 << 14) - 1  # raw samples are clamped to 14 bits, so x << 16 fits an int32
GAIN_FRAC = 16  # calibration gain: mN per count in Q16
CONTROL_GAIN_FRAC = 16  # deadband controller gain: nm per tick per mN in Q16
EXCESS_LIMIT_mN = 1 << 24  # 16.8 kN: far beyond any cable, bounds the controller's product
Y_FRAC = 16  # FC output (normalised tension) before it is scaled to mN

INT16 = (-(1 << 15), (1 << 15) - 1)
INT32 = (-(1 << 31), (1 << 31) - 1)
REGION_DIRECTIONS = _region.DIRECTIONS  # (faces, 3) small integers: each face's projection of a pose
REGION_FACES = _region.FACES


region_faces = _region.face_count  # the faces of a build of n cables


# --------------------------------------------------------------------------- primitives
def round_shift(v, s):
    """(v + 2^(s-1)) >> s for s >= 1, elementwise; s may be an array (per-row shifts, checked when a model is made)."""
    s = np.asarray(s, np.int64)
    if s.ndim == 0 and s < 1:
        raise ValueError("round_shift needs shifts >= 1")
    return (np.asarray(v, np.int64) + (np.int64(1) << (s - 1))) >> s


def sat16(v):
    return np.minimum(np.maximum(np.asarray(v, np.int64), INT16[0]), INT16[1])


def sat32(v):
    return np.minimum(np.maximum(np.asarray(v, np.int64), INT32[0]), INT32[1])


def requantize(v, mult, shift):
    """Scale an int64 by a real factor given as int32 mult / 2^shift, rounded and saturated to int32."""
    return sat32(round_shift(np.asarray(v, np.int64) * np.asarray(mult, np.int64), shift))


def multiplier(real: float) -> tuple[int, int]:
    """(mult, shift) with mult in [2^29, 2^30] and mult / 2^shift = real, for requantize."""
    if not real > 0 or not math.isfinite(real):
        raise ValueError(f"cannot represent the scale factor {real}")
    e = math.floor(math.log2(real))
    shift = 29 - e
    if not 1 <= shift <= 62:
        raise ValueError(f"the scale factor {real} is outside what a 64-bit requantize can hold")
    return int(round(real * 2.0 ** shift)), shift


# --------------------------------------------------------------------------- activation tables
def table(fn, bits: int, range_log2: int) -> np.ndarray:
    """2^bits + 1 samples of fn over [0, 2^range_log2] in Q0.15 (int16, saturated); negative inputs use symmetry."""
    x = np.arange((1 << bits) + 1) * (2.0 ** range_log2 / (1 << bits))
    return sat16(np.round(fn(x) * 32768.0)).astype(np.int64)


SIGMOID_TABLE = table(lambda x: 1.0 / (1.0 + np.exp(-x)), LUT_BITS, SIGMOID_RANGE_LOG2)
TANH_TABLE = table(np.tanh, LUT_BITS, TANH_RANGE_LOG2)


def lut(tab: np.ndarray, range_log2: int, x, frac: int, odd: bool):
    """fn(x) for x with `frac` fractional bits, interpolated in a table over [0, 2^range_log2]; Q0.15 out.

    Negative inputs use the symmetry (odd: fn(-x) = -fn(x), as tanh; otherwise fn(-x) = 1 - fn(x), as the
    sigmoid), so the interpolation error is antisymmetric; inputs past the table hold its last entry.
    """
    x = np.asarray(x, np.int64)
    bits = len(tab).bit_length() - 1
    seg = frac + range_log2 - bits  # log2 of the segment width in input LSBs
    if seg < 1:
        raise ValueError(f"the table needs inputs with at least {bits - range_log2 + 1} fractional bits")
    a = np.abs(x)
    end = np.int64(1) << (frac + range_log2)
    inside = np.minimum(a, end - 1)
    i = inside >> seg
    r = inside & ((np.int64(1) << seg) - 1)
    y = np.where(a >= end, tab[-1], tab[i] + round_shift((tab[i + 1] - tab[i]) * r, seg))
    return np.where(x >= 0, y, -y if odd else 32768 - y)


def sigmoid(z, frac: int = Z_FRAC):
    """Gate sigmoid of a pre-activation (Q4.11 by default), Q0.15 out."""
    return lut(SIGMOID_TABLE, SIGMOID_RANGE_LOG2, z, frac, odd=False)


def tanh(x, frac: int = Z_FRAC):
    """tanh of x with `frac` (>= 8) fractional bits, Q0.15 out."""
    return lut(TANH_TABLE, TANH_RANGE_LOG2, x, frac, odd=True)


# --------------------------------------------------------------------------- sensor chain
@njit(cache=True)
def _filter_run(state, raw):
    out = np.empty(raw.shape, np.int64)
    half = np.int64(1) << (FILTER_SHIFT - 1)
    for n in range(raw.shape[0]):
        for ch in range(raw.shape[1]):
            x = min(max(raw[n, ch], 0), ADC_MAX)
            # y += round((x - y) / 256), all in Q16: the fraction survives, so no truncation bias
            state[ch] += ((x << FILTER_FRAC) - state[ch] + half) >> FILTER_SHIFT
            out[n, ch] = state[ch]
    return out


def filter_prime(first_raw) -> np.ndarray:
    """Filter state (Q16 counts, int32) started at the first sample, so it does not rise from zero."""
    return np.clip(np.asarray(first_raw, np.int64), 0, ADC_MAX) << FILTER_FRAC


def filter_run(state: np.ndarray, raw) -> np.ndarray:
    """Feed raw ADC samples (n, 3) through the 255/256 filter; updates `state` in place, returns every state."""
    # written as a compiled loop because the recursion cannot be vectorised; the arithmetic is the spec's
    return _filter_run(state, np.ascontiguousarray(raw, np.int64))


def tare_offset(raw) -> np.ndarray:
    """Zero-load offset in Q16 counts: the mean of 2^k raw samples (2^k, 3), cables slack."""
    raw = np.asarray(raw, np.int64)
    k = len(raw).bit_length() - 1
    if len(raw) != 1 << k:
        raise ValueError("tare needs a power-of-two number of samples")
    v = np.clip(raw, 0, ADC_MAX).sum(axis=0) << FILTER_FRAC
    return v if k == 0 else round_shift(v, k)


def gain_q16(millinewton_per_count) -> np.ndarray:
    return np.round(np.asarray(millinewton_per_count, float) * (1 << GAIN_FRAC)).astype(np.int64)


def tension_mN(filtered_q16, offset_q16, gain):
    """Calibrated tension in mN (int32) from the filter state: gain * (y - offset)."""
    return sat32(round_shift((np.asarray(filtered_q16, np.int64) - offset_q16) * gain, FILTER_FRAC + GAIN_FRAC))


# --------------------------------------------------------------------------- the network
class QuantizedLSTM:
    """A quantized LSTM-H -> FC-32 -> ReLU -> FC-3 with its number formats; see host.fixedpoint.quantize for how it is made.

    Arrays (int64 holding the C++ types): w_ih (4H,3) int16, w_hh (4H,H) int16, lstm_frac (4H,) weight bits per row,
    lstm_bias (4H,) at Q(frac+15); fc1_w (32,H), fc1_frac, fc1_bias at Q(frac+15); fc2_w (3,32), fc2_frac,
    fc2_bias at Q(frac+head_frac); input and output affine maps as (offset, mult, shift).

    The deadband head (host.learn.uncertainty): lam_w (3,32) int16 on the same FC-32 activations, lam_bias, and
    lam_shift, the rows' right shift to mN (lam_w = w 2^(shift - head_frac), lam_bias = b 2^shift for w, b in mN),
    giving each cable's deadband in mN, clamped to [lam_floor_mN, lam_ceil_mN]. A fixed deadband is
    the head with zero weights and floor = ceil = lambda_mN. band_lo_mN / band_hi_mN: the measured tension band the
    training data kept per cable (the band guard, band_guard); the int32 limits when unbounded.
    """

    FIELDS = ("in_offset_nm", "in_mult", "in_shift", "w_ih", "w_hh", "lstm_frac", "lstm_bias", "fc1_w", "fc1_frac",
              "fc1_bias", "fc2_w", "fc2_frac", "fc2_bias", "out_offset_mN", "out_mult", "out_shift",
              "lam_w", "lam_shift", "lam_bias", "lam_floor_mN", "lam_ceil_mN", "band_lo_mN", "band_hi_mN")

    def __init__(self, hidden: int, cell_frac: int, head_frac: int, lambda_mN, model_id: bytes,
                 model_rate_hz: int = 100, region_lo_nm=None, region_hi_nm=None, **arrays):
        if hidden not in SUPPORTED_HIDDEN:
            raise ValueError(f"LSTM with {hidden} units is not supported by the firmware (supported: "
                             f"{', '.join(map(str, SUPPORTED_HIDDEN))})")
        self.hidden, self.cell_frac, self.head_frac = hidden, int(cell_frac), int(head_frac)
        self.model_rate_hz = int(model_rate_hz)  # the rate of the training data: the LSTM steps at this rate
        self.lambda_mN = np.asarray(lambda_mN, np.int64)
        self.model_id = bytes(model_id)
        # the cable count is the input weights' width (3 when a model is made without them)
        cables = int(np.shape(arrays["w_ih"])[1]) if "w_ih" in arrays and np.ndim(arrays["w_ih"]) == 2 else INPUTS
        self.cables = cables
        faces = region_faces(cables)
        # the training data's region (host.data.region faces, int32 nm): the controller stays inside it; unbounded if absent
        unbounded = _region.bounds_nm(None, cables)
        self.region_lo_nm = np.asarray(unbounded[0] if region_lo_nm is None else region_lo_nm, np.int64)
        self.region_hi_nm = np.asarray(unbounded[1] if region_hi_nm is None else region_hi_nm, np.int64)
        if (self.region_lo_nm.shape != (faces,) or self.region_hi_nm.shape != (faces,)
                or np.any(self.region_lo_nm > self.region_hi_nm) or self.region_lo_nm.min() < INT32[0]
                or self.region_hi_nm.max() > INT32[1]):
            raise ValueError(f"the region needs {faces} int32 bounds per side with lo <= hi")
        arrays = {**self.fixed_deadband(self.lambda_mN), **arrays}  # a model made without them: fixed, unbounded
        missing = set(self.FIELDS) - set(arrays)
        if missing:
            raise ValueError(f"missing quantized arrays: {', '.join(sorted(missing))}")
        for name in self.FIELDS:
            setattr(self, name, np.asarray(arrays[name], np.int64))
        if np.any(self.lam_shift > 62) or np.any(self.lam_floor_mN < 0) or np.any(self.lam_floor_mN > self.lam_ceil_mN) or np.any(
                self.band_lo_mN > self.band_hi_mN):
            raise ValueError("the deadband needs 0 <= floor <= ceiling and the tension band lo <= hi, per cable")
        shifts = (self.in_shift, self.lstm_frac + Q15 - Z_FRAC, self.fc1_frac + Q15 - self.head_frac,
                  self.fc2_frac + self.head_frac - Y_FRAC, self.out_shift, self.lam_shift)
        if min(int(np.min(v)) for v in shifts) < 1:
            raise ValueError("the model's number formats leave a rounding shift below 1 bit")
        if not CELL_FRAC_RANGE[0] <= self.cell_frac <= CELL_FRAC_RANGE[1] or not 0 <= self.head_frac <= Q15:
            raise ValueError(f"the cell format needs {CELL_FRAC_RANGE[0]}..{CELL_FRAC_RANGE[1]} fractional bits "
                             "and the head format 0..15")

    def arrays(self) -> dict:
        return {name: getattr(self, name) for name in self.FIELDS}

    @staticmethod
    def fixed_deadband(lambda_mN) -> dict:
        """The deadband head of a fixed deadband (floor = ceiling = lambda) and an unbounded tension band."""
        lam = np.asarray(lambda_mN, np.int64).reshape(-1)  # one per cable
        n = len(lam)
        return {"lam_w": np.zeros((n, HEAD), np.int64), "lam_shift": np.full(n, Q15, np.int64),
                "lam_bias": np.zeros(n, np.int64), "lam_floor_mN": lam.copy(), "lam_ceil_mN": lam.copy(),
                "band_lo_mN": np.full(n, INT32[0], np.int64), "band_hi_mN": np.full(n, INT32[1], np.int64)}

    @property
    def adaptive(self) -> bool:
        """Whether the deadband follows the head (floor below ceiling), or is fixed."""
        return bool(np.any(self.lam_floor_mN < self.lam_ceil_mN))

    def zero_state(self, batch: int = 1):
        return np.zeros((batch, self.hidden), np.int64), np.zeros((batch, self.hidden), np.int64)

    def input(self, q_nm):
        """Normalised command, Q3.12 int16, from cable positions in nm (B, 3)."""
        return sat16(round_shift((np.asarray(q_nm, np.int64) - self.in_offset_nm) * self.in_mult, self.in_shift))

    def step(self, state, q_nm):
        """One tick for every stream: (h, c) and commands (B, 3) nm -> new (h, c), F_int (B, 3) mN."""
        state, f_int, _ = self.step_with_deadband(state, q_nm)
        return state, f_int

    def step_with_deadband(self, state, q_nm):
        """step, and the model's deadband for this tick (B, 3) mN: its head, clamped to [floor, ceiling]."""
        h, c = state
        x = self.input(q_nm)
        n = self.hidden
        acc = self.lstm_bias + ((x @ self.w_ih.T) << (Q15 - X_FRAC)) + h @ self.w_hh.T  # Q(frac+15)
        z = sat16(round_shift(acc, self.lstm_frac + Q15 - Z_FRAC))
        i, f = sigmoid(z[:, :n]), sigmoid(z[:, n:2 * n])
        g, o = tanh(z[:, 2 * n:3 * n]), sigmoid(z[:, 3 * n:])
        cf = self.cell_frac
        c = sat32(round_shift(f * c + ((i * g) << (cf - Q15)), Q15))  # one rounding, from Q(cf+15)
        h = sat16(round_shift(o * tanh(c, cf), Q15))
        a = np.maximum(sat16(round_shift(self.fc1_bias + h @ self.fc1_w.T, self.fc1_frac + Q15 - self.head_frac)), 0)
        y = sat32(round_shift(self.fc2_bias + a @ self.fc2_w.T, self.fc2_frac + self.head_frac - Y_FRAC))  # Q16
        f_int = sat32(self.out_offset_mN + requantize(y, self.out_mult, self.out_shift))
        raw = sat32(round_shift(self.lam_bias + a @ self.lam_w.T, self.lam_shift))  # mN
        lam = np.minimum(np.maximum(raw, self.lam_floor_mN), self.lam_ceil_mN)
        return (h, c), f_int, lam

    def run(self, q_nm: np.ndarray, state=None):
        """Stream a command sequence (B, T, 3) nm; returns F_int (B, T, 3) mN and the final state."""
        q_nm = np.asarray(q_nm, np.int64)
        state = self.zero_state(q_nm.shape[0]) if state is None else state
        out = np.empty(q_nm.shape, np.int64)
        for t in range(q_nm.shape[1]):
            state, out[:, t] = self.step(state, q_nm[:, t])
        return out, state


# --------------------------------------------------------------------------- the controller
def control_gain_q16(beta_mm_per_s_per_N: float, rate_hz: float) -> int:
    """The paper's beta as nm per tick per mN, Q16: beta [mm/s/N] * 1e6 nm/mm / 1e3 mN/N / rate."""
    return int(round(beta_mm_per_s_per_N * 1000.0 / rate_hz * (1 << CONTROL_GAIN_FRAC)))


def deadband_step(offset_nm, setpoint_nm, f_ext_mN, lambda_mN, gain, max_step_nm, q_min_nm, q_max_nm, take_up=None):
    """Paper eq. 8 for one tick: the compliance offset moves by -beta (F_ext - lambda sign F_ext) outside +-lambda.

    The step is limited to +-max_step_nm and the command setpoint + offset to [q_min, q_max]; take_up (bool per
    cable, optional): slack cables, which step +max_step_nm instead. Returns (new offset, command), int32 nm each:
    the candidate command, before the region guard (region_guard) of a compliant tick.
    """
    e = np.clip(np.asarray(f_ext_mN, np.int64), -EXCESS_LIMIT_mN, EXCESS_LIMIT_mN)  # keeps e * gain in int64
    lam = np.asarray(lambda_mN, np.int64)
    excess = np.where(e > lam, e - lam, np.where(e < -lam, e + lam, 0))
    step = np.clip(round_shift(-excess * gain, CONTROL_GAIN_FRAC), -max_step_nm, max_step_nm)
    if take_up is not None:
        step = np.where(np.asarray(take_up, bool), np.int64(max_step_nm), step)
    setpoint = np.asarray(setpoint_nm, np.int64)
    command = np.clip(setpoint + np.asarray(offset_nm, np.int64) + step, q_min_nm, q_max_nm)
    return sat32(command - setpoint), command


def region_violation(q_nm, lo_nm, hi_nm):
    """How far a pose (..., 3) nm lies outside the region: the sum over faces of max(0, lo - d.q, d.q - hi), int64."""
    q = np.asarray(q_nm, np.int64)
    proj = q @ _region.directions(q.shape[-1]).T
    return np.sum(np.maximum(0, np.maximum(np.asarray(lo_nm, np.int64) - proj, proj - np.asarray(hi_nm, np.int64))),
                  axis=-1)


def region_guard(previous_nm, candidate_nm, lo_nm, hi_nm):
    """Moves from the previous command toward the candidate, cable by cable (0, 1, 2), each kept only if it does not
    increase region_violation; a refused cable holds its previous command. Returns (command (3,) int64, refused).

    Inside, any move that stays inside is allowed; at a face, moves outward stop; from outside, only moves that
    bring the pose no further out (so it can only come back). A move of zero is always kept.
    """
    command = np.array(previous_nm, np.int64)
    candidate = np.asarray(candidate_nm, np.int64)
    violation = region_violation(command, lo_nm, hi_nm)
    refused = False
    for k in range(len(command)):
        trial = command.copy()
        trial[k] = candidate[k]
        v = region_violation(trial, lo_nm, hi_nm)
        if v <= violation:
            command, violation = trial, v
        else:
            refused = True
    return command, refused


def band_guard(previous_nm, candidate_nm, tension_mN, lo_mN, hi_mN):
    """Keeps each cable's tension from going further out of the band its model was trained in.

    Pulling a cable in raises its tension and letting it out lowers it, so a cable measured above its band keeps only
    moves that let it out, and one below only moves that take it up; inside the band every move is kept. Returns
    (candidate (3,) int64, outside): outside is 1 when any cable's measured tension is outside its band.
    """
    previous = np.asarray(previous_nm, np.int64)
    candidate = np.asarray(candidate_nm, np.int64)
    tension = np.asarray(tension_mN, np.int64)
    above, below = tension > np.asarray(hi_mN, np.int64), tension < np.asarray(lo_mN, np.int64)
    refused = (above & (candidate > previous)) | (below & (candidate < previous))
    return np.where(refused, previous, candidate), int(np.any(above | below))


def tick_deadband(control_lambda_mN, model_lambda_mN):
    """The deadband a tick uses per cable: the one set in the parameters where it is above 0, else the model's."""
    fixed = np.asarray(control_lambda_mN, np.int64)
    return np.where(fixed > 0, fixed, np.asarray(model_lambda_mN, np.int64))


# --------------------------------------------------------------------------- one control tick
def run_pipeline(model: QuantizedLSTM, setpoints_nm, raw, gain, offset_q16, control: dict, compliant,
                 model_divider: int = 1) -> dict:
    """The firmware's tick sequence over T ticks: raw (T, S, 3) ADC samples, setpoints (T, 3), compliant (T,) flags.

    Per tick: the tick's S samples go through the filter (primed by the very first sample); then
    F_int = model(command applied this tick) on every model_divider-th tick (held in between, so a model trained at
    100 Hz serves a 1 kHz loop), tension = calibrated filter state, F_ext = tension - F_int,
    and the next command comes from the deadband controller (compliant tick) or the clamped setpoint, which also
    clears the controller's offset.
    `control` holds lambda_mN (0 for a cable: the model's deadband of the tick, tick_deadband), gain_q16,
    max_step_nm, q_min_nm, q_max_nm. A compliant tick's candidate command goes through band_guard (the measured
    tension against the model's band) and then region_guard from the previous tick's command, with the model's region;
    `region_flag` (T,) is 1 on the ticks the region guard refused a move, `band_flag` (T,) on those a cable's tension
    was outside the band. Returns (T, 3) int64 arrays (with lambda_mN, the deadband used), region_flag and band_flag.
    """
    setpoints = np.asarray(setpoints_nm, np.int64)
    compliant = np.broadcast_to(np.asarray(compliant, bool), setpoints.shape[:1])
    raw = np.asarray(raw, np.int64)
    ticks, per_tick = raw.shape[:2]
    state = filter_prime(raw[0, 0])
    cables = raw.shape[2]
    filtered = filter_run(state, raw.reshape(-1, cables))[per_tick - 1::per_tick]
    tension = tension_mN(filtered, offset_q16, gain)
    lo, hi = control["q_min_nm"], control["q_max_nm"]
    command = np.clip(setpoints[0], lo, hi)
    offset = np.zeros(cables, np.int64)
    out = {k: np.empty((ticks, cables), np.int64)
           for k in ("tension_mN", "f_int_mN", "f_ext_mN", "command_nm", "lambda_mN")}
    out["region_flag"] = np.zeros(ticks, np.int64)
    out["band_flag"] = np.zeros(ticks, np.int64)
    out["tension_mN"][:] = tension
    lstm_state = model.zero_state(1)
    f_int = np.zeros((1, cables), np.int64)
    model_lam = np.zeros((1, cables), np.int64)
    for t in range(ticks):
        if t % model_divider == 0:
            lstm_state, f_int, model_lam = model.step_with_deadband(lstm_state, command[None])
        f_ext = sat32(tension[t] - f_int[0])
        lam = tick_deadband(control["lambda_mN"], model_lam[0])
        if compliant[t]:
            _, candidate = deadband_step(offset, setpoints[t], f_ext, lam, control["gain_q16"],
                                         control["max_step_nm"], lo, hi)
            candidate, out["band_flag"][t] = band_guard(command, candidate, tension[t], model.band_lo_mN,
                                                        model.band_hi_mN)
            command, out["region_flag"][t] = region_guard(command, candidate, model.region_lo_nm, model.region_hi_nm)
            offset = sat32(command - setpoints[t])
        else:
            offset, command = np.zeros(cables, np.int64), np.clip(setpoints[t], lo, hi)
        out["f_int_mN"][t], out["f_ext_mN"][t], out["command_nm"][t] = f_int[0], f_ext, command
        out["lambda_mN"][t] = lam
    return out
