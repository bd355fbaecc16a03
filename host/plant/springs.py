"""An analytic three-cable plant for the tests: linear springs, Coulomb friction and a first-order servo per cable.

Not the built-in simulator, on purpose: it shares none of its code, configuration or shape of `describe()`, so the
collector, training, evaluation, `host compare` and SITL are seen to work from the plant interface alone.

Each cable, independently:

    servo:   u += (command - u) * (1 - exp(-dt / servo_time))           first-order lag of the wheel, mm
    cable:   a spring k_cable (N/mm) from the wheel to a slider, taut past `taut_mm` of take-up
    slider:  held by a spring k_body (N/mm) to the frame and by Coulomb friction of `friction_N`: it stays put
             while the force on it is within +-friction_N, and otherwise moves just as far as friction allows
    gauge:   counts = gain * T + offset on the cable's tension T, white noise of `noise_counts` rms per tick,
             then the board's first-order filter (weight `filter_a` per tick); calibrated with the nominal gain

The friction makes the tension depend on the direction of motion (hysteresis of 2 * friction_N * k_cable /
(k_cable + k_body)), the servo lag on speed: enough history for an LSTM to learn and a memoryless model to miss.
"""

from __future__ import annotations

import math

import numpy as np

from host.plant import Plant, PlantLimits, PlantSamples


class SpringRobot(Plant):
    """Deterministic given its parameters and seed (the seed only draws the gauge noise)."""

    def __init__(self, seed: int = 0, rate_hz: float = 100.0, k_cable: float = 4.0, k_body: float = 4.0,
                 friction_N: float = 1.5, servo_time: float = 0.05, taut_mm: float = 10.0, home_tension: float = 15.0,
                 travel_mm: tuple[float, float] = (0.0, 45.0), max_safe_tension_N: float = 60.0,
                 gain: float = 50.0, gain_error=(0.01, -0.015, 0.02), offset: float = 200.0,
                 offset_error=(4.0, -3.0, 2.0), noise_counts: float = 4.0, filter_a: float = 0.8):
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be positive, not {rate_hz!r}")
        self.rate_hz = float(rate_hz)
        self.k_cable, self.k_body, self.friction_N = float(k_cable), float(k_body), float(friction_N)
        self.servo_time, self.taut_mm, self.home_tension = float(servo_time), float(taut_mm), float(home_tension)
        self._limits = PlantLimits(tuple(travel_mm), float(max_safe_tension_N))
        self.gain, self.offset = float(gain), float(offset)
        self.gain_true = self.gain * (1.0 + np.asarray(gain_error, float))
        self.offset_true = self.offset + np.asarray(offset_error, float)
        self.noise_counts, self.filter_a = float(noise_counts), float(filter_a)
        self.servo_alpha = -math.expm1(-1.0 / (self.rate_hz * self.servo_time))
        self.seed = int(seed)
        self.reset(self.seed)

    # ----------------------------------------------------------------- state
    def reset(self, seed: int) -> None:
        """At rest at home, the slider where the springs balance with no friction load; reseeds the noise."""
        self.seed = int(seed)
        self.rng = np.random.default_rng(self.seed)
        self.ticks = 0
        self.wheel = self.home_cables()
        self.slider = np.full(3, self.home_tension / self.k_body)
        counts = self.gain_true * self.home_tension + self.offset_true
        self.filtered = counts.copy()  # the board's filter, with noise
        self.filtered_clean = counts.copy()  # the same filter without it: the noise floor's reading

    def power_cycle(self, seed: int) -> bool:
        self.reset(seed)
        return True

    @property
    def time(self) -> float:
        return self.ticks / self.rate_hz

    def home_cables(self) -> np.ndarray:
        # the two springs in series carry the home tension with the slider at its friction-free balance
        return np.full(3, self.taut_mm + self.home_tension * (1.0 / self.k_cable + 1.0 / self.k_body))

    @property
    def limits(self) -> PlantLimits:
        return self._limits

    def describe(self) -> dict:
        return {
            "plant": "springs",
            # the mechanics and the gauges' true response: a model trained on another set of them is refused
            "identity": {"plant": "springs", "k_cable_N_per_mm": self.k_cable, "k_body_N_per_mm": self.k_body,
                         "friction_N": self.friction_N, "servo_time_s": self.servo_time, "taut_mm": self.taut_mm,
                         "gain_true": self.gain_true.tolist(), "offset_true": self.offset_true.tolist(),
                         "rate_hz": self.rate_hz},
            "calibration": {"gain_counts_per_newton": [self.gain] * 3, "offset_counts": [self.offset] * 3},
            "seed": self.seed, "rate_hz": self.rate_hz,
        }

    def noise_floor(self) -> dict:
        """The analytic floor: white noise through the first-order filter, sd * sqrt((1 - a) / (1 + a)) counts."""
        a = self.filter_a
        sd = self.noise_counts * math.sqrt((1 - a) / (1 + a)) / self.gain
        return {"sd_N": sd, "mae_N": sd * math.sqrt(2.0 / math.pi), "rmse_N": sd}

    # ----------------------------------------------------------------- SITL (host.plant.AnalogGauges)
    adc_bits = 12

    @property
    def gauge_noise_counts(self) -> float:
        return self.noise_counts

    def gauge_counts(self, tension_N: np.ndarray) -> np.ndarray:
        return self.gain_true * np.asarray(tension_N, float) + self.offset_true

    # ----------------------------------------------------------------- stepping
    def _tension(self) -> np.ndarray:
        """Move each slider as far as friction lets it, and return the cables' tension."""
        kc, kb, fc = self.k_cable, self.k_body, self.friction_N
        stretch = self.wheel - self.taut_mm  # take-up past taut, measured from the slider's zero
        taut = stretch - self.slider > 0.0
        pull = np.where(taut, kc * (stretch - self.slider), 0.0)
        force = pull - kb * self.slider  # on the slider, positive toward the wheel
        # sliding: the slider settles where the net force is exactly the friction; slack cables only feel the body
        k_total = np.where(taut, kc + kb, kb)
        drive = np.where(taut, kc * stretch, 0.0)
        slid_up = (drive - fc) / k_total
        slid_down = (drive + fc) / k_total
        self.slider = np.where(force > fc, slid_up, np.where(force < -fc, slid_down, self.slider))
        return np.maximum(kc * (stretch - self.slider), 0.0)

    def step(self, cables, stage=None, tip_force=None) -> PlantSamples:
        cables = np.asarray(cables, dtype=float)
        if cables.ndim == 1:
            cables = cables[None, :]
        if cables.ndim != 2 or cables.shape[1] != 3 or not np.all(np.isfinite(cables)):
            raise ValueError(f"cables must be finite numbers of shape (n, 3), not {cables.shape}")
        if tip_force is not None and np.any(np.asarray(tip_force) != 0):
            raise ValueError("the spring robot has no tip to push")
        if stage is not None and np.any(np.asarray(stage) != 0):
            raise ValueError("the spring robot has no insertion stage")
        n = len(cables)
        tension = np.empty((n, 3))
        wheel = np.empty((n, 3))
        adc = np.empty((n, 3))
        clean = np.empty((n, 3))
        noise = self.rng.standard_normal((n, 3)) * self.noise_counts
        a = self.filter_a
        for k in range(n):
            self.wheel = self.wheel + (cables[k] - self.wheel) * self.servo_alpha
            t = self._tension()
            counts = self.gain_true * t + self.offset_true
            self.filtered = a * self.filtered + (1 - a) * (counts + noise[k])
            self.filtered_clean = a * self.filtered_clean + (1 - a) * counts
            tension[k], wheel[k], adc[k], clean[k] = t, self.wheel, self.filtered, self.filtered_clean
        t0 = self.ticks
        self.ticks += n
        return PlantSamples(
            time=(t0 + 1 + np.arange(n)) / self.rate_hz, command=cables.copy(),
            tension=(adc - self.offset) / self.gain, adc=adc, cable=wheel, tension_true=tension,
            tension_internal=tension.copy(), tension_external=np.zeros((n, 3)), tip=np.full((n, 3), np.nan),
            contact_force=np.zeros(n), stage=np.zeros(n), tension_clean=(clean - self.offset) / self.gain)
