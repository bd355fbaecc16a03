"""The strain-gauge chain in floating point: ADC quantisation and the paper's 255/256 low-pass, shared by the kernel and tests."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def adc_code(x, adc_max):
    """The ADC's reading of an analogue value in counts: round to nearest, clamp to the converter's range."""
    code = math.floor(x + 0.5)
    return min(max(code, 0.0), adc_max)


@njit(cache=True, inline="always")
def filter_update(y, x, a):
    """One sample of y[n] = a*y[n-1] + (1-a)*x[n]; a = 255/256 in the paper."""
    return a * y + (1.0 - a) * x


@njit(cache=True)
def lowpass(x, y0, a):
    """The filter applied to a whole sample sequence, starting from state y0."""
    y = np.empty(x.shape[0])
    state = y0
    for n in range(x.shape[0]):
        state = filter_update(state, x[n], a)
        y[n] = state
    return y


def raw_samples(prev_counts, counts, per_tick: int, noise_counts: float, rng: np.random.Generator,
                adc_max: int) -> np.ndarray:
    """Raw ADC samples (T, per_tick, 3) of an analogue level moving linearly from prev_counts to counts (T, 3)
    across each tick, plus white noise of rms noise_counts, rounded and clamped to [0, adc_max]: what the
    firmware's 20 kHz converter reads (SITL, replay files)."""
    prev, now = np.atleast_2d(np.asarray(prev_counts, float)), np.atleast_2d(np.asarray(counts, float))
    frac = (np.arange(1, per_tick + 1) / per_tick)[None, :, None]
    clean = prev[:, None, :] + (now - prev)[:, None, :] * frac
    return np.clip(np.round(clean + rng.normal(0.0, noise_counts, clean.shape)), 0, adc_max).astype("<u2")


def filter_weight(shift: int) -> float:
    """a = 1 - 2**-shift: shift 8 gives the paper's 255/256."""
    return 1.0 - 2.0 ** -shift


def time_constant_samples(a: float) -> float:
    """Samples for the step response to reach 1 - 1/e: -1/ln(a), about 2**shift for the paper's filter."""
    return -1.0 / math.log(a)


def filtered_noise_sd(noise_var: float, a: float, samples: int) -> float:
    """Std of the filter's response to `samples` of white noise of variance noise_var, starting from zero."""
    return math.sqrt((1 - a) ** 2 * noise_var * (1 - a ** (2 * samples)) / (1 - a * a))


def stationary_noise_sd(noise_var: float, a: float) -> float:
    """Std of the filtered white noise once the filter has forgotten its start."""
    return math.sqrt((1 - a) ** 2 * noise_var / (1 - a * a))
