"""The built-in simulated robot: a Plant backed by the compiled kernel, with seeded sensor noise and a loads-free twin."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from host.plant import Bar, Obstacle, Plane, Plant, PlantLimits, PlantSamples, Tube
from host.sim import kernel as K
from host.sim.config import RobotConfig, load_config
from host.sim.sensor import filter_weight, filtered_noise_sd, stationary_noise_sd

SENSOR_MODES = ("fast", "exact")
WAVES_PER_SIGNAL = 6  # sinusoids in each slow variation (and as many again for the shared room temperature)
BENCH_SEED_TAG = 0x6265  # keeps the bench effects' draws apart from the noise stream, which stays as it was
# the bench effects that need the kernel's per-tick work; the friction spreads are drawn once per reset
BENCH_KEYS = ("sensor.thermal_offset", "sensor.thermal_gain", "servo.jitter", "servo.zero_drift",
              "servo.play_variation", "tendons.creep_compliance")


@dataclass(frozen=True)
class Layout:
    """Where the tendons run: their directions (n, 2), the segment each ends on (it runs through every sub-segment
    up to that segment's end), each segment's axial stiffness and each sub-segment's segment (the kernel's arrays)."""

    dirs: np.ndarray
    tendon_seg: np.ndarray
    seg_kax: np.ndarray
    sub_seg: np.ndarray


def tendon_layout(cfg: RobotConfig) -> Layout:
    """Segment s's tendon m points at first_tendon_angle + s * segment_twist + m * 360 deg / tendons_per_segment and
    ends on the segment's last disk; a segment is a 1/segments share of the backbone, so backbone.axial_stiffness
    (of the whole backbone) times the segment count is each segment's."""
    si = cfg.si
    ns = int(si("geometry.disk_count")) - 1
    segments = cfg.segments
    per = int(si("geometry.tendons_per_segment"))
    subs = ns // segments
    angle0 = si("geometry.first_tendon_angle")
    if segments == 1 and per == 3:  # the paper's robot, in the arithmetic its recordings were made with
        dirs = np.array([[math.cos(angle0 + i * 2 * math.pi / 3), math.sin(angle0 + i * 2 * math.pi / 3)] for i in range(3)])
        seg_kax = np.array([si("backbone.axial_stiffness")])
    else:
        twist = si("geometry.segment_twist")
        angles = [angle0 + s * twist + m * 2 * math.pi / per for s in range(segments) for m in range(per)]
        dirs = np.array([[math.cos(a), math.sin(a)] for a in angles])
        seg_kax = np.full(segments, si("backbone.axial_stiffness") * segments)
    tendon_seg = np.repeat(np.arange(segments), per).astype(np.int64)
    return Layout(dirs, tendon_seg, seg_kax, np.arange(ns, dtype=np.int64) // subs)


def pack_parameters(cfg: RobotConfig, sensor_mode: str):
    """The kernel's parameter vector and per-sub-segment arrays, derived from the configuration (SI)."""
    si = cfg.si
    ns = int(si("geometry.disk_count")) - 1
    if ns > K.MAX_SUB:
        raise ValueError(f"at most {K.MAX_SUB + 1} disks are supported")
    h = si("geometry.disk_spacing")
    P = np.zeros(K.N_PARAMS)
    P[K.P_R] = si("geometry.tendon_offset")
    P[K.P_H] = h
    P[K.P_NS] = ns
    P[K.P_EI_H] = si("backbone.bending_stiffness") / h
    P[K.P_STIFFEN] = si("backbone.stiffening")
    P[K.P_KH] = si("backbone.hysteresis_stiffness")
    P[K.P_MHY] = si("backbone.hysteresis_moment")
    P[K.P_KV] = si("backbone.viscoelastic_stiffness")
    P[K.P_TAU_V] = si("backbone.relaxation_time")
    P[K.P_KP] = si("tendons.proximal_stiffness")
    P[K.P_KD] = si("tendons.distal_stiffness")
    P[K.P_UTAUT] = si("tendons.taut_position")
    P[K.P_MUS] = si("tendons.static_friction")
    P[K.P_MUK] = si("tendons.kinetic_friction")
    P[K.P_WRAP0] = si("tendons.base_wrap_angle")
    P[K.P_F0] = si("tendons.base_friction")
    P[K.P_CSLIP] = si("tendons.slip_viscosity")
    P[K.P_TRAVEL] = si("servo.travel")
    P[K.P_FSTALL] = si("servo.holding_torque") / si("servo.wheel_radius")
    P[K.P_V0] = si("servo.no_load_speed")
    P[K.P_KPOS] = si("servo.position_gain")
    P[K.P_DB] = si("servo.deadband")
    P[K.P_BL] = si("servo.backlash")
    P[K.P_DELAY] = si("servo.command_delay")
    P[K.P_FRAME] = si("servo.frame_period")
    dt = si("simulation.timestep")
    P[K.P_DT] = dt
    P[K.P_TICK] = 1.0 / si("sensor.control_rate")
    P[K.P_STEPS_PER_TICK] = round(P[K.P_TICK] / dt)
    P[K.P_SAMPLES_PER_STEP] = round(si("sensor.sample_rate") * dt)
    P[K.P_FILTER_A] = filter_weight(int(si("sensor.filter_shift")))
    P[K.P_ADC_MAX] = 2 ** int(si("sensor.adc_bits")) - 1
    g = np.asarray(si("environment.gravity_direction"), float)
    P[K.P_GRAV_X:K.P_GRAV_Z + 1] = si("environment.gravity") * g / np.linalg.norm(g)
    P[K.P_KC] = si("environment.contact_stiffness")
    P[K.P_CC] = si("environment.contact_damping")
    P[K.P_MU_WALL] = si("environment.wall_friction")
    P[K.P_RDISK] = si("geometry.disk_radius")
    P[K.P_NOISE] = si("sensor.noise")
    P[K.P_EXACT] = 1.0 if sensor_mode == "exact" else 0.0
    P[K.P_BENCH] = 1.0 if any(si(key) > 0 for key in BENCH_KEYS) else 0.0
    P[K.P_FRIC_SPREAD] = 1.0 if si("tendons.friction_spread") > 0 else 0.0
    P[K.P_THERM_OFF] = si("sensor.thermal_offset")
    P[K.P_THERM_GAIN] = si("sensor.thermal_gain")
    P[K.P_JITTER] = si("servo.jitter")
    # jitter draws take the last n noise columns, after those of exact mode; 0 = no jitter columns
    n = cfg.tendon_count
    P[K.P_JITTER_COL] = K.noise_samples_column(n) + (n * int(P[K.P_STEPS_PER_TICK] * P[K.P_SAMPLES_PER_STEP])
                                                    if sensor_mode == "exact" else 0) if P[K.P_JITTER] > 0 else 0
    P[K.P_ZERO_DRIFT] = si("servo.zero_drift")
    P[K.P_PLAY_VAR] = si("servo.play_variation")
    P[K.P_CREEP_J] = si("tendons.creep_compliance")
    P[K.P_CREEP_PERM] = si("tendons.creep_permanent")
    P[K.P_CREEP_RATE] = -math.expm1(-P[K.P_TICK] / si("tendons.creep_time"))  # per-tick relaxation fraction

    masses = np.zeros(ns + 1)
    masses[1:] = si("backbone.disk_mass") + si("backbone.hose_mass") / ns
    # diagonal of the mass matrix about each sub-segment's pivot (its middle, straight pose)
    inertia = np.array([sum(masses[k] * ((k - j - 0.5) * h) ** 2 for k in range(j + 1, ns + 1)) for j in range(ns)])
    stiffness = P[K.P_EI_H] + P[K.P_KH] + P[K.P_KV]
    damping = 2.0 * si("backbone.damping_ratio") * np.sqrt(stiffness * inertia)
    return P, tendon_layout(cfg), inertia, damping, masses


def home_cables(cfg: RobotConfig) -> np.ndarray:
    """Cable take-up (mm) that gives every cable the configured home tension on the straight robot."""
    si = cfg.si
    t0 = si("tendons.home_tension")
    if cfg.tendon_count == 3 and cfg.segments == 1:
        u = si("tendons.taut_position") + t0 * (1 / si("tendons.proximal_stiffness") + 1 / si("tendons.distal_stiffness")
                                                 + 3 / si("backbone.axial_stiffness"))
        return np.full(3, u * 1000.0)
    # each segment shortens under every tendon through it; a tendon's path shortens by the sum below its end
    layout = tendon_layout(cfg)
    through = np.array([np.count_nonzero(layout.tendon_seg >= s) for s in range(cfg.segments)])
    shortening = np.cumsum(through * t0 / layout.seg_kax)[layout.tendon_seg]
    u = si("tendons.taut_position") + t0 * (1 / si("tendons.proximal_stiffness") + 1 / si("tendons.distal_stiffness"))
    return (u + shortening) * 1000.0


def _pack_obstacles(obstacles: list[Obstacle]) -> np.ndarray:
    rows = np.zeros((max(1, len(obstacles)), K.OBS_WIDTH))
    for n, ob in enumerate(obstacles):
        if isinstance(ob, Tube):
            second_radius = ob.bend_radius if ob.second_bend_radius is None else ob.second_bend_radius
            rows[n, :9] = [K.OBS_TUBE, ob.entry_z / 1000, ob.straight_length / 1000, ob.bend_radius / 1000,
                           math.radians(ob.bend_angle), math.radians(ob.bend_direction), ob.inner_radius / 1000,
                           second_radius / 1000, math.radians(ob.second_bend_angle)]
        elif isinstance(ob, Plane):
            normal = np.asarray(ob.normal, float)
            norm = np.linalg.norm(normal)
            if norm == 0:
                raise ValueError("plane normal must not be zero")
            rows[n, :7] = [K.OBS_PLANE, *(np.asarray(ob.point, float) / 1000), *(normal / norm)]
        elif isinstance(ob, Bar):
            axis = np.asarray(ob.axis, float)
            norm = np.linalg.norm(axis)
            if norm == 0 or not ob.radius >= 0:
                raise ValueError("a bar needs a non-zero axis and a radius of 0 or more")
            rows[n, :8] = [K.OBS_BAR, *(np.asarray(ob.point, float) / 1000), *(axis / norm), ob.radius / 1000]
        else:
            raise TypeError(f"unknown obstacle {ob!r}")
    return rows


class SimulatedRobot(Plant):
    """The paper's robot in simulation. Deterministic given the configuration and the seed."""

    CHUNK_TICKS = {"fast": 65536, "exact": 2048}

    def __init__(self, config: RobotConfig | None = None, seed: int = 0, sensor: str = "fast",
                 control_rate_hz: float | None = None):
        if sensor not in SENSOR_MODES:
            raise ValueError(f"sensor mode must be one of {SENSOR_MODES}, not {sensor!r}")
        cfg = config if config is not None else load_config()
        if control_rate_hz is not None:
            cfg = cfg.with_overrides({"sensor.control_rate": (float(control_rate_hz), "Hz")})
        self.config = cfg
        self.sensor_mode = sensor
        self.P, self.layout, self.inertia, self.damping, self.masses = pack_parameters(cfg, sensor)
        self.dirs = self.layout.dirs
        self.cables = cfg.tendon_count
        self.rate_hz = cfg.si("sensor.control_rate")
        self.ns = int(self.P[K.P_NS])
        self.samples_per_tick = int(self.P[K.P_STEPS_PER_TICK] * self.P[K.P_SAMPLES_PER_STEP])
        si = cfg.si
        self.gain_nominal = si("sensor.gain")
        self.offset_nominal = si("sensor.offset")
        self.gain_true = self.gain_nominal * (1.0 + np.asarray(si("sensor.gain_error")))
        self.offset_true = self.offset_nominal + np.asarray(si("sensor.offset_error"))
        self._obstacles: list[Obstacle] = []
        self._packed_obstacles = _pack_obstacles([])
        self._free_P = self.P  # the parameters without obstacles; with them, P may take shorter steps
        self.contact_substeps = 1
        self.reset(seed)

    # ----------------------------------------------------------------- state
    def reset(self, seed: int | None = None) -> None:
        """Straight robot at rest, every cable at the home tension; reseeds the noise."""
        if seed is not None:
            self.seed = int(seed)
        self.rng = np.random.default_rng(self.seed)
        self._tip_m = None  # straight again: backbone() draws the rest spacing until the next step
        ns, n_inst = self.ns, 2
        self.b = np.zeros((n_inst, ns, 2))
        self.v = np.zeros((n_inst, ns, 2))
        self.ph = np.zeros((n_inst, ns, 2))
        self.bv = np.zeros((n_inst, ns, 2))
        home = home_cables(self.config) / 1000.0
        t0 = self.config.si("tendons.home_tension")
        self.motor = np.tile(home, (n_inst, 1))
        self.wheel = self.motor.copy()
        self.slip = np.tile(home - self.P[K.P_UTAUT] - t0 / self.P[K.P_KP], (n_inst, 1))
        nt = self.cables
        self.stuck = np.ones((n_inst, nt))
        self.tp = np.full((n_inst, nt), t0)
        self.td = np.full((n_inst, nt), t0)
        self.q_ext = np.zeros((n_inst, ns, 2))  # generalized external and gravity forces, kept between refreshes
        self.f_axial = np.zeros(n_inst)  # axial load they put on the backbone
        self.prev_origins = np.zeros((ns + 1, 3))
        self.anchors = np.zeros((ns + 1, 4))  # wall-friction anchor xyz and an in-contact flag per disk
        self.creep = np.zeros((n_inst, nt))  # total creep elongation of each tendon (m): freshly tensioned at reset
        self.creep_set = np.zeros((n_inst, nt))  # its permanent part
        self.taut = np.full((n_inst, nt), self.P[K.P_UTAUT])  # where each tendon goes taut: taut_position + creep
        self._draw_bench_effects()
        self.ring = np.tile(home, (K.RING, 1))
        self.latched = home.copy()
        phase = self.rng.uniform(0.0, self.P[K.P_FRAME])
        self.clock = np.array([0.0, 0.0, phase, 0.0, 0.0])
        self.twin_active = False
        si = self.config.si
        a = self.P[K.P_FILTER_A]
        # fast mode treats ADC rounding as uniform noise of 1/12 count^2 added to the white noise
        noise_var = si("sensor.noise") ** 2 + (1.0 / 12.0 if self.sensor_mode == "fast" else 0.0)
        self.P[K.P_A_TICK] = a ** self.samples_per_tick
        self.P[K.P_SD_TICK] = filtered_noise_sd(noise_var, a, self.samples_per_tick)
        rho = math.exp(-1.0 / (self.rate_hz * si("sensor.drift_time")))
        self.P[K.P_RHO_DRIFT] = rho
        self.P[K.P_SD_DRIFT] = si("sensor.drift") * math.sqrt(1 - rho * rho)
        stationary = stationary_noise_sd(noise_var, a) ** 2
        drift_sd = si("sensor.drift")
        self.drift = self.rng.normal(0.0, drift_sd, nt) if drift_sd > 0 else np.zeros(nt)
        x0 = self.gain_true * t0 + self.offset_true + self.drift
        self.w_noise = self.rng.normal(0.0, math.sqrt(stationary), nt)
        self.y_det = x0.copy()
        self.y_clean = self.gain_true * t0 + self.offset_true  # the noise floor's reading: no drift, no noise
        self.y_exact = x0 + self.w_noise
        self._last_stage = 0.0

    def _draw_bench_effects(self) -> None:
        """This run's friction and slow-variation sinusoids, from the plant seed; no draws while the effects are off."""
        si = self.config.si
        rng = np.random.default_rng([self.seed, BENCH_SEED_TAG])
        spread = si("tendons.friction_spread")
        self.fric = np.exp(spread * rng.standard_normal(self.cables)) if spread > 0 else np.ones(self.cables)
        spread = si("backbone.friction_spread")
        scale = np.exp(spread * rng.standard_normal(self.ns)) if spread > 0 else np.ones(self.ns)
        self.mhy_seg = si("backbone.hysteresis_moment") * scale
        nw = WAVES_PER_SIGNAL
        # columns: amplitude, cos and sin of the phase step per tick, current cos and sin (see kernel.WAVE_*)
        rows = K.wave_rows(self.cables)
        self.waves = np.zeros((rows, 2 * nw, 5))
        self.waves[:, :, 1] = 1.0
        if self.P[K.P_BENCH] < 0.5:
            return
        lo, hi = math.log(si("environment.slow_period_min")), math.log(si("environment.slow_period_max"))

        def draw():  # nw sinusoids of random phase and log-uniform period, unit rms in total
            omega = 2 * math.pi / np.exp(rng.uniform(lo, hi, nw))
            phase = rng.uniform(0.0, 2 * math.pi, nw)
            return np.full(nw, math.sqrt(2.0 / nw)), omega, phase

        shared = si("sensor.thermal_shared")
        room = draw()
        for row in range(rows):
            own = draw()
            parts = [own]
            if row < self.cables:  # gauges: their own temperature plus the common room temperature
                parts = [(own[0] * math.sqrt(1 - shared), *own[1:]), (room[0] * math.sqrt(shared), *room[1:])]
            for n, (amp, omega, phase) in enumerate(parts):
                cols = slice(n * nw, (n + 1) * nw)
                self.waves[row, cols, 0] = amp
                self.waves[row, cols, 1] = np.cos(omega / self.rate_hz)
                self.waves[row, cols, 2] = np.sin(omega / self.rate_hz)
                self.waves[row, cols, 3] = np.cos(phase)
                self.waves[row, cols, 4] = np.sin(phase)

    @property
    def time(self) -> float:
        return self.clock[0] / self.rate_hz

    def power_cycle(self, seed: int) -> bool:
        # switching the robot off and on restarts its electronics and mechanics, not the bench: the cables keep
        # their creep, the gauges and servos their temperature, the guides their friction (reset() draws anew)
        bench = [arr.copy() for arr in (self.creep, self.creep_set, self.taut, self.waves, self.fric, self.mhy_seg)]
        self.reset(seed)
        for arr, kept in zip((self.creep, self.creep_set, self.taut, self.waves, self.fric, self.mhy_seg), bench):
            arr[...] = kept
        return True

    def set_obstacles(self, obstacles: list[Obstacle]) -> None:
        self._packed_obstacles = _pack_obstacles(list(obstacles))
        self._obstacles = list(obstacles)
        self._set_substeps(self._stable_substeps() if obstacles else 1)

    def _stable_substeps(self) -> int:
        """Steps per configured step that keep the explicit contact penalty stable on the lightest disk: the
        contact's frequency and damping times the step both at most 0.5 (the undamped limit is 2). A divisor of the
        step's gauge samples, so every sample keeps its place; 1 for a robot whose disks are heavy enough (every
        single-segment preset: 0.33 and 0.14), more for light lumped disks at long steps (two-segment: 4)."""
        P = self._free_P
        mass = float(self.masses[1:].min())
        dt, spp = float(P[K.P_DT]), int(P[K.P_SAMPLES_PER_STEP])
        omega = math.sqrt(max(float(P[K.P_KC]), 0.0) / mass)
        need = max(omega * dt, float(P[K.P_CC]) * dt / mass) / 0.5
        divisors = [k for k in range(1, spp + 1) if spp % k == 0]
        return next((k for k in divisors if k >= need), divisors[-1])

    def _set_substeps(self, k: int) -> None:
        if k == self.contact_substeps:
            return
        P = self._free_P.copy() if k > 1 else self._free_P
        if k > 1:
            P[K.P_DT] = self._free_P[K.P_DT] / k
            P[K.P_STEPS_PER_TICK] = self._free_P[K.P_STEPS_PER_TICK] * k
            P[K.P_SAMPLES_PER_STEP] = self._free_P[K.P_SAMPLES_PER_STEP] / k
        self.clock[1] = round(self.clock[1] * k / self.contact_substeps)  # the step count keeps the time (step * dt)
        self.P, self.contact_substeps = P, k

    def describe(self) -> dict:
        return {
            "plant": "simulator",
            "sensor_mode": self.sensor_mode,
            "seed": self.seed,
            "rate_hz": self.rate_hz,
            "robot_config": self.config.as_document(),
            "calibration": {"gain_counts_per_newton": [self.gain_nominal] * self.cables,
                            "offset_counts": [self.offset_nominal] * self.cables},
        }

    def home_cables(self) -> np.ndarray:
        return home_cables(self.config)

    @property
    def segments(self) -> list[list[int]]:
        seg = self.layout.tendon_seg
        return [[int(i) for i in np.flatnonzero(seg == s)] for s in range(self.config.segments)]

    @property
    def limits(self) -> PlantLimits:
        # the file values as the collector has always read them (from the configuration document), so that the
        # clipped commands stay bit for bit those of the committed recordings
        servo = self.config.as_document()["servo"]
        return PlantLimits((0.0, float(servo["travel"]["value"])), float(servo["max_safe_force"]["value"]))

    # ----------------------------------------------------------------- the shape, for drawings
    def backbone(self, subdivide: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """The backbone now, base first: frame origins (ns*subdivide + 1, 3) in m and rotations (…, 3, 3), the
        disks at every `subdivide`-th row. The kernel's forward kinematics of the bending state and the stage, each
        constant-curvature sub-segment cut into `subdivide` equal arcs; the chain is scaled onto the last tick's tip,
        since the disks' spacing under the cables' axial load lives only inside the kernel."""
        m = max(1, int(subdivide))
        bend = np.ascontiguousarray(np.repeat(np.asarray(self.b[0], float) / m, m, axis=0))
        n = len(bend)
        origins, rots = np.zeros((n + 1, 3)), np.zeros((n + 1, 3, 3))
        stage_z = float(self.clock[3])
        K._fk(bend, np.full(n, float(self.P[K.P_H]) / m), n, stage_z, origins, rots, np.zeros((n, 3)))
        tip = getattr(self, "_tip_m", None)
        if tip is not None:
            base = np.array([0.0, 0.0, stage_z])
            reach, wanted = np.linalg.norm(origins[-1] - base), np.linalg.norm(tip - base)
            if reach > 0:
                origins = base + (origins - base) * (wanted / reach)
        return origins, rots

    # ----------------------------------------------------------------- SITL (host.plant.AnalogGauges)
    @property
    def adc_bits(self) -> int:
        return int(self.config.si("sensor.adc_bits"))

    @property
    def gauge_noise_counts(self) -> float:
        return float(self.config.si("sensor.noise"))

    def gauge_counts(self, tension_N: np.ndarray) -> np.ndarray:
        """The gauges' analogue level: true gain and offset, and this moment's slow drift (no temperature drift,
        as SITL has always had it)."""
        return self.gain_true * np.asarray(tension_N, float) + self.offset_true + self.drift

    def noise_floor(self) -> dict:
        """Error of a perfect predictor of the noise-free reading: the filtered white noise (plus ADC rounding),
        the slow drift and the gauges' temperature drift, which no command history can predict. Per cable, in N,
        for the fast sensor model; the gain part of the temperature drift is taken at the home tension."""
        si = self.config.si
        a = self.P[K.P_FILTER_A]
        noise_var = si("sensor.noise") ** 2 + 1.0 / 12.0
        # gauge temperature drift: its zero, and its gain taken at the home tension (a typical one)
        thermal = si("sensor.thermal_offset") ** 2 + (si("sensor.thermal_gain") * self.gain_nominal
                                                      * si("tendons.home_tension")) ** 2
        sd_counts = math.sqrt(stationary_noise_sd(noise_var, a) ** 2 + si("sensor.drift") ** 2 + thermal)
        sd = sd_counts / self.gain_nominal
        return {"sd_N": sd, "mae_N": sd * math.sqrt(2.0 / math.pi), "rmse_N": sd}

    # ----------------------------------------------------------------- stepping
    def _noise_for(self, n: int) -> np.ndarray:
        """All random draws for n ticks in one array, row by row, so results do not depend on block sizes."""
        nt = self.cables
        width = K.noise_samples_column(nt) + (nt * self.samples_per_tick if self.sensor_mode == "exact" else 0)
        width += nt if self.P[K.P_JITTER_COL] > 0 else 0  # servo jitter, when on
        return self.rng.standard_normal((n, width))

    def step(self, cables, stage=None, tip_force=None) -> PlantSamples:
        cables = np.asarray(cables, dtype=float)
        if cables.ndim == 1:
            cables = cables[None, :]
        if cables.ndim != 2 or cables.shape[1] != self.cables:
            raise ValueError(f"cables must have shape (n, {self.cables}), not {cables.shape}")
        n = cables.shape[0]
        stage = np.full(n, self._last_stage) if stage is None else np.broadcast_to(np.asarray(stage, float), (n,))
        tip_force = np.zeros((n, 3)) if tip_force is None else np.broadcast_to(np.asarray(tip_force, float), (n, 3))
        for name, arr in (("cables", cables), ("stage", stage), ("tip_force", tip_force)):
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"{name} must be finite numbers")
        loaded = bool(self._obstacles) or bool(np.any(tip_force != 0))
        if loaded and not self.twin_active:
            # the twin starts as an exact copy, then never sees loads: its tensions are F_int
            for arr in (self.b, self.v, self.ph, self.bv, self.motor, self.wheel, self.slip, self.stuck, self.tp, self.td,
                        self.q_ext, self.f_axial, self.creep, self.creep_set, self.taut):
                arr[1] = arr[0]
            self.twin_active = True
        n_inst = 2 if self.twin_active else 1
        obstacles = self._packed_obstacles if self._obstacles else np.zeros((1, K.OBS_WIDTH))
        nt = self.cables
        # the kernel writes each chunk's rows straight into arrays for the whole call (no concatenation after)
        out = {name: np.empty((n, nt)) for name in ("adc", "tp", "tp_int", "wheel", "clean", "td", "td_int")}
        out["tip"] = np.empty((n, 3))
        out["contact"] = np.empty(n)
        t_start = self.clock[0]
        chunk = self.CHUNK_TICKS[self.sensor_mode]
        for start in range(0, n, chunk):
            stop = min(n, start + chunk)
            self._run(cables[start:stop], stage[start:stop], tip_force[start:stop], obstacles, n_inst,
                      {name: rows[start:stop] for name, rows in out.items()})
            self._tip_m = out["tip"][stop - 1].copy()  # fixes the disks' spacing under axial load for backbone()
        if n:
            self._last_stage = float(stage[-1])
        return PlantSamples(
            time=(t_start + 1 + np.arange(n)) / self.rate_hz,
            command=cables.copy(),
            tension=(out["adc"] - self.offset_nominal) / self.gain_nominal,
            adc=out["adc"],
            cable=out["wheel"] * 1000.0,
            tension_true=out["tp"],
            tension_internal=out["tp_int"],
            tension_external=out["tp"] - out["tp_int"],
            tip=out["tip"] * 1000.0,
            contact_force=out["contact"],
            stage=np.array(stage, dtype=float),
            tension_clean=(out["clean"] - self.offset_nominal) / self.gain_nominal,
            tension_external_distal=out["td"] - out["td_int"],
        )

    def _run(self, cables, stage, tip_force, obstacles, n_inst, out: dict) -> None:
        """One chunk of ticks through the kernel, its reports written into the row slices `out`."""
        noise = self._noise_for(cables.shape[0])
        lay = self.layout
        K.run_block(
            self.P, lay.dirs, lay.tendon_seg, lay.seg_kax, lay.sub_seg, self.inertia, self.damping, self.masses,
            np.ascontiguousarray(cables / 1000.0), np.ascontiguousarray(stage / 1000.0),
            # a copy: a given tip force is a read-only broadcast, which Numba would compile the whole kernel again for
            np.array(tip_force, dtype=float, order="C"), obstacles, len(self._obstacles),
            n_inst, self.twin_active,
            self.b, self.v, self.ph, self.bv, self.motor, self.wheel, self.slip, self.stuck, self.tp, self.td,
            self.q_ext, self.f_axial, self.prev_origins, self.anchors, self.ring, self.clock, self.latched,
            self.y_det, self.y_exact, self.w_noise, self.drift, self.gain_true, self.offset_true,
            noise,
            out["adc"], out["tp"], out["tp_int"], out["wheel"], out["tip"], out["contact"],
            self.creep, self.creep_set, self.taut, self.waves, self.fric, self.mhy_seg,
            self.y_clean, out["clean"], out["td"], out["td_int"], ((0,) * self.cables, (0,) * self.config.segments),
        )
