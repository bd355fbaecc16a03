"""Replay files: recorded ticks fed to the firmware core offline, for bit-exact comparison with host.fixedpoint.spec.

A replay input holds a header of int32 words (REPLAY_FIELDS, generated into the C++ by host.firmware.codegen), then
n words each of the gauges' gains and offsets and of the deadbands (PER_CABLE_FIELDS, n the header's cable count, which
must be the build's), optional tare samples, then per tick n int32 setpoints (nm), an int32 mode
(1 compliant, 0 follow the setpoint) and S x n uint16 raw ADC samples. The output holds per tick 5 n + 2 int32 (the
firmware's TickOutput): tension, F_int, F_ext (mN), the next command (nm), the deadband used (mN), the region flag
(1: the guard held a cable that tick) and the band flag (1: a cable's tension was outside the model's band).
`raw_from_recording` rebuilds 20 kHz samples from a recording.
"""

from __future__ import annotations

import subprocess
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from host.fixedpoint import spec as fx
from host.sim.sensor import raw_samples

MAGIC = 0x50524354  # "TCRP" little-endian
VERSION = 3  # 2: model_divider; 3: the cable count, and per-cable words after the header
REPLAY_FIELDS = ("magic", "version", "ticks", "samples_per_tick", "tare_log2", "model_divider", "cables",
                 "control_gain_q16", "max_step_nm", "q_min_nm", "q_max_nm")
PER_CABLE_FIELDS = ("gain_q16", "offset_q16", "lambda_mN")
OUTPUT_COLUMNS = ("tension_mN", "f_int_mN", "f_ext_mN", "command_nm", "lambda_mN")
OUTPUT_FLAGS = ("region_flag", "band_flag")


@dataclass
class Replay:
    setpoints_nm: np.ndarray  # (T, n) int, n cables
    raw: np.ndarray  # (T, S, n) uint16 ADC samples
    gain_q16: np.ndarray  # (n,)
    offset_q16: np.ndarray  # (n,)
    control: dict  # lambda_mN, gain_q16, max_step_nm, q_min_nm, q_max_nm
    compliant: np.ndarray  # (T,) bool: the deadband controller acts on this tick
    tare_raw: np.ndarray | None = None  # (2^k, n) samples, slack cables, replacing offset_q16
    model_divider: int = 1  # the LSTM steps every this many ticks
    extra: dict = field(default_factory=dict)

    def header(self) -> np.ndarray:
        c = self.control
        tare_log2 = -1 if self.tare_raw is None else len(self.tare_raw).bit_length() - 1
        n = self.cables
        words = [MAGIC, VERSION, len(self.setpoints_nm), self.raw.shape[1], tare_log2, self.model_divider, n,
                 c["gain_q16"], c["max_step_nm"], c["q_min_nm"], c["q_max_nm"]]
        assert len(words) == len(REPLAY_FIELDS)
        per_cable = [np.broadcast_to(np.asarray(v, np.int64), (n,)) for v in (self.gain_q16, self.offset_q16,
                                                                              c["lambda_mN"])]
        return np.concatenate([np.asarray(words, np.int64), *per_cable]).astype("<i4")

    @property
    def cables(self) -> int:
        return int(np.shape(self.setpoints_nm)[1])

    def write(self, path: str | Path) -> None:
        ticks, spt = self.raw.shape[:2]
        n = self.cables
        body = np.zeros(ticks, dtype=[("setpoint", "<i4", n), ("mode", "<i4"), ("raw", "<u2", (spt, n))])
        body["setpoint"] = self.setpoints_nm
        body["mode"] = np.asarray(self.compliant, bool)
        body["raw"] = self.raw
        with open(path, "wb") as fh:
            fh.write(self.header().tobytes())
            if self.tare_raw is not None:
                fh.write(np.asarray(self.tare_raw, "<u2").tobytes())
            fh.write(body.tobytes())

    def reference(self, model: fx.QuantizedLSTM) -> dict:
        """What the firmware must output, from the Python specification."""
        offset = self.offset_q16 if self.tare_raw is None else fx.tare_offset(self.tare_raw)
        return fx.run_pipeline(model, self.setpoints_nm, self.raw, self.gain_q16, offset, self.control, self.compliant,
                               self.model_divider)


def read_output(path: str | Path, cables: int = fx.INPUTS) -> dict:
    n = int(cables)
    width = n * len(OUTPUT_COLUMNS)
    data = np.fromfile(path, "<i4").astype(np.int64).reshape(-1, width + len(OUTPUT_FLAGS))
    out = {name: data[:, n * k:n * k + n] for k, name in enumerate(OUTPUT_COLUMNS)}
    out.update({name: data[:, width + k] for k, name in enumerate(OUTPUT_FLAGS)})
    return out


def run_native(program: str | Path, blob: str | Path, replay_in: str | Path, replay_out: str | Path) -> None:
    """Run the native firmware build's replay command; raises RuntimeError with its one-line complaint."""
    result = subprocess.run([str(program), "replay", str(blob), str(replay_in), str(replay_out)],
                            capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError((result.stderr or result.stdout).strip())


def raw_from_recording(adc: np.ndarray, samples_per_tick: int, noise_counts: float, seed: int) -> np.ndarray:
    """20 kHz raw samples (T, S, n) whose filtered value follows a recording's per-tick ADC readings.

    Linear interpolation between ticks plus white noise of the given rms, rounded to counts and clamped to 12 bits.
    """
    adc = np.asarray(adc, float)
    return raw_samples(np.vstack([adc[:1], adc[:-1]]), adc, samples_per_tick, noise_counts,
                       np.random.default_rng(seed), 4095)
