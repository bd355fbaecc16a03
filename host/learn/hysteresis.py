"""Hysteresis operators of the cable commands: play (backlash) inputs for the predictor, and a Prandtl–Ishlinskii
baseline.

A play operator of width r follows its input only once the input has moved r past it: p_t = clamp(p_(t-1), q_t - r,
q_t + r), starting at p = q at each power-on (the board has no other history). (q - p) / r, in [-1, 1], says from which
side and how far into its play band a cable last came: the memory a servo's backlash and a stick-slip friction band
leave, which an LSTM fed only q must learn to carry itself. Written here, not taken from a library: it is three lines
per tick, and it must match the firmware's integer version exactly where it runs there.
"""

from __future__ import annotations

import numpy as np

from host.learn.widths import PI_WIDTHS_MM, PLAY_WIDTHS_MM  # noqa: F401  (re-exported with the operators)


def _play_loop(commands, starts, width):
    out = np.empty_like(commands)
    p = commands[0].copy()
    for t in range(commands.shape[0]):
        if starts[t]:
            p[:] = commands[t]
        for k in range(commands.shape[1]):
            q = commands[t, k]
            p[k] = min(max(p[k], q - width), q + width)
        out[t] = p
    return out


_compiled = None


def play(commands_mm: np.ndarray, runs: np.ndarray, width_mm: float) -> np.ndarray:
    """Each cable's play operator output (n, cables) mm, restarted at every run's first tick."""
    global _compiled
    if _compiled is None:  # compiled on first use, so importing the widths (the CLI's help) stays cheap
        from numba import njit

        _compiled = njit(cache=True)(_play_loop)
    starts = np.concatenate([[True], np.diff(runs) != 0])
    return _compiled(np.ascontiguousarray(commands_mm, np.float64), starts, float(width_mm))


def play_features(commands_mm: np.ndarray, runs: np.ndarray, widths_mm) -> np.ndarray:
    """(q - p) / r for every width (outer) and cable (inner): (n, cables x widths), each in [-1, 1]."""
    cols = [(commands_mm - play(commands_mm, runs, w)) / w for w in widths_mm]
    return np.concatenate(cols, axis=1).astype(np.float32) if cols else np.zeros((len(commands_mm), 0), np.float32)


class PrandtlIshlinskii:
    """Per cable, the tension as a linear sum of a constant, the three commands and every cable's play operators at
    PI_WIDTHS_MM (a Prandtl–Ishlinskii model with cross-coupling), fitted by least squares: the classical hysteresis
    model, memory-less apart from its operators."""

    def __init__(self, widths_mm=PI_WIDTHS_MM):
        self.widths = tuple(widths_mm)
        self.coef = None

    def regressors(self, commands_mm: np.ndarray, runs: np.ndarray) -> np.ndarray:
        ops = [play(commands_mm, runs, w) for w in self.widths]
        return np.concatenate([np.ones((len(commands_mm), 1)), commands_mm, *ops], axis=1)

    def fit(self, commands_mm, runs, tension_N) -> "PrandtlIshlinskii":
        a = self.regressors(commands_mm, runs)
        self.coef = np.linalg.lstsq(a, tension_N, rcond=None)[0]
        return self

    def predict(self, commands_mm, runs) -> np.ndarray:
        return self.regressors(commands_mm, runs) @ self.coef

    @property
    def parameters(self) -> int:
        return int(self.coef.size)
