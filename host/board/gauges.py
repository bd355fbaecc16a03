"""Gauge calibration as a robot owner does it, over the firmware's protocol: `host tare` and `host calibrate gauges`.

The board turns each cable's filtered ADC reading y into a tension with its gauge calibration (set_params' gauge
group, reported in hello_reply): tension (mN) = gain x (y - offset), gain in mN per count and offset in counts, both
Q16. Here the same numbers are shown as one reads an amplifier: counts per newton (1000 / gain) and the zero reading
in counts (offset). Both procedures measure telemetry's raw gauge reading (gauge_q2, the filtered counts before
calibration), so what they find does not depend on the calibration the board has.

- tare: with every cable unloaded (unhooked from the robot, or slack), the board averages 2^n raw samples of each
  gauge and takes the means as its zeros (the protocol's `tare`); the gains stay.
- calibrate: known loads hung on each cable in turn (masses on the unhooked cable, or a spring scale held steady);
  at each load the reading is averaged once it has settled, and per cable a least-squares line through (load,
  reading) gives the gain and the zero. A fit is refused, one line per problem, with fewer than 3 distinct loads (two
  fix a line and leave nothing to check it by), a reading at the converter's rail, a gauge that does not answer its
  load (or answers on another cable's channel, or backwards), or a point further off the line than the residual limit.

Both set the low railed threshold of each cable from its zero (half of it): a gauge whose reading falls there reads
a tension no cable can have (it would push), so it is broken or disconnected. A zero at the rail (an amplifier that
reads 0 V unloaded) switches that check off, with a warning: such a gauge reads the same dead or slack.

The loads come from a person at the bench (PromptRig: prompts, Enter to go on) or, in SITL, from the simulator
(SimulatedRig on host.firmware.sitl.GaugeRig), which hangs each load on its cable itself.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

import numpy as np

from host.protocol import messages as pm
from host.protocol.commands import fault_names, gauge_message, gauge_q16, request
from host.protocol.link import Link, LinkError

Q16 = 1 << 16
STANDARD_GRAVITY = 9.80665  # m/s^2; the local value differs by up to 0.3 % (--gravity)
MIN_DISTINCT_LOADS = 3
MIN_RESPONSE_COUNTS = 5.0  # a gauge whose reading moves less than this over the loads did not answer them
RESIDUAL_SHARE = 0.02  # default residual limit: 2 % of the load span ...
MIN_RESIDUAL_N = 0.05  # ... and at least this
UNSTEADY_COUNTS = 3.0  # a filtered reading wandering more than this (sd) while measured: a load still swinging
# a tare that moves a zero by more than this: the cable was probably still loaded (a working pretension is 10-20 N,
# an amplifier's zero drifts by a fraction of a newton), and every tension after it reads that much low
TARE_SHIFT_N = 3.0
CALIBRATE_MODES = (pm.Mode.IDLE, pm.Mode.HOLD, pm.Mode.FAULT)  # the modes whose motion does not follow the gauges


class CalibrationError(RuntimeError):
    """A calibration or tare that cannot go on, or whose result is refused; one line."""


# --------------------------------------------------------------------------- the board's calibration
@dataclass(frozen=True)
class BoardCalibration:
    """A board's gauge calibration as hello_reply reports it (the values in force)."""

    gain_q16: tuple  # mN per count, Q16, per cable
    offset_q16: tuple  # zero reading, counts Q16
    rail_low: tuple  # a raw sample below it is railed (0: never)
    rail_high: tuple  # at or above it, railed
    adc_max: int

    @property
    def counts_per_N(self) -> np.ndarray:
        return 1000.0 * Q16 / np.asarray(self.gain_q16, float)

    @property
    def zero_counts(self) -> np.ndarray:
        return np.asarray(self.offset_q16, float) / Q16

    def describe(self) -> dict:
        """For recordings and JSON: the board's numbers, and what they mean in counts per N and counts."""
        return {"source": "board", "gain_counts_per_newton": [float(v) for v in self.counts_per_N],
                "offset_counts": [float(v) for v in self.zero_counts],
                "gain_mN_per_count_q16": list(self.gain_q16), "offset_counts_q16": list(self.offset_q16),
                "rail_low_counts": list(self.rail_low), "rail_high_counts": list(self.rail_high),
                "adc_max": self.adc_max}


def board_calibration(hello: pm.HelloReply) -> BoardCalibration:
    return BoardCalibration(tuple(int(v) for v in hello.gauge_gain_q16), tuple(int(v) for v in hello.gauge_offset_q16),
                            tuple(int(v) for v in hello.rail_low_counts), tuple(int(v) for v in hello.rail_high_counts),
                            int(hello.adc_max))


def calibration_q16(counts_per_N, zero_counts) -> tuple[tuple, tuple]:
    """(gain_q16, offset_q16) per cable for the board from counts per N and zero readings in counts."""
    try:
        return gauge_q16(counts_per_N, zero_counts)
    except ValueError as exc:
        raise CalibrationError(str(exc)) from None


def low_rail_for(zero_counts: float) -> int:
    """The low railed threshold for a gauge whose zero reads `zero_counts`: half of it (0, off, at the rail)."""
    return max(0, int(math.floor(zero_counts / 2.0)))


def _low_rails(zeros, rail_low) -> tuple:
    return tuple(low_rail_for(z) for z in zeros) if rail_low is None else tuple(int(rail_low) for _ in zeros)


def _rail_warnings(zeros, rails) -> list[str]:
    return [f"cable {k + 1} reads {z:.1f} counts unloaded: its amplifier's zero is at the converter's rail, so a "
            f"slack cable and a dead gauge read the same; its low railed check is off (--rail-low sets one)"
            for k, (z, r) in enumerate(zip(zeros, rails)) if r == 0]


# --------------------------------------------------------------------------- loads
@dataclass(frozen=True)
class Load:
    newtons: float
    text: str  # as given, with its unit ("0.5 kg", "5 N")

    def __str__(self) -> str:
        return self.text if self.text.endswith(" N") else f"{self.text} ({self.newtons:.3g} N)"


_NUMBER = re.compile(r"^\s*([+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)\s*([A-Za-z]*)\s*$")
_UNITS = {"n": ("N", 1.0, False), "kg": ("kg", 1.0, True), "g": ("g", 1e-3, True)}


def _split(item: str) -> tuple[float, str | None]:
    m = _NUMBER.match(item)
    if not m:
        raise ValueError(f"'{item.strip()}' is not a load: a number with an optional unit (N, kg or g), e.g. 5N or 0.5kg")
    unit = m.group(2).lower() or None
    if unit is not None and unit not in _UNITS:
        raise ValueError(f"unknown unit '{m.group(2)}' in '{item.strip()}': loads are in N, kg or g")
    return float(m.group(1)), unit


def _load(value: float, unit: str, gravity: float) -> Load:
    if not math.isfinite(value) or value < 0:
        raise ValueError(f"a load must be a finite number of at least 0 (a cable only pulls), not {value:g}")
    name, scale, mass = _UNITS[unit]
    return Load(value * scale * gravity if mass else value, f"{value:g} {name}")


def parse_load(text: str, gravity: float = STANDARD_GRAVITY) -> Load:
    """One load: '5', '5N', '0.5 kg', '200g' (a number alone is newtons)."""
    value, unit = _split(text)
    return _load(value, unit or "n", gravity)


def check_planned(loads: list[Load]) -> None:
    """ValueError unless planned loads can give a fit (at least MIN_DISTINCT_LOADS distinct ones): said before any
    is hung, not after."""
    distinct = len({round(load.newtons, 9) for load in loads})
    if distinct < MIN_DISTINCT_LOADS:
        raise ValueError(f"{distinct} distinct load{'s' if distinct != 1 else ''}; at least {MIN_DISTINCT_LOADS} are "
                         "needed (two fix a line and leave nothing to check it by)")


def parse_loads(text: str, gravity: float = STANDARD_GRAVITY) -> list[Load]:
    """'0,5,10,20' (N), '0,0.5,1,2kg' (a unit on one load is the unit of those without one), '0,500g,1kg' (with
    several units every load but 0 needs its own)."""
    items = text.split(",")
    if any(not item.strip() for item in items):
        raise ValueError(f"loads must be numbers separated by commas, not '{text}'")
    split = [_split(item) for item in items]
    units = {u for _, u in split if u is not None}
    if len(units) > 1 and any(u is None and v != 0 for v, u in split):  # 0 is 0 in any unit
        raise ValueError("give a unit on every load when they differ, e.g. 0,500g,1kg")
    default = units.pop() if len(units) == 1 else "n"
    return [_load(v, u or default, gravity) for v, u in split]


# --------------------------------------------------------------------------- reading the gauges
@dataclass
class Reading:
    """The filtered raw reading of each gauge over a window of telemetry (counts), and the board's tension (N)."""

    counts: np.ndarray
    sd_counts: np.ndarray
    tension_N: np.ndarray
    frames: int
    first_tick: int
    last_tick: int


def read_gauges(link: Link, settle_s: float, average_s: float) -> Reading:
    """Wait `settle_s` of robot time from now, then average telemetry over `average_s` (ticks, so SITL running faster
    than real time and a board give the same windows)."""
    rate = link.hello.control_rate_hz
    wall = 10.0 + 3.0 * (settle_s + average_s)
    try:
        now = link.wait_telemetry(1, timeout=wall)[-1].tick
    except LinkError:
        raise CalibrationError(f"no telemetry from {link.name}: the board sends none (telemetry divider 0?)") from None
    start = now + int(math.ceil(settle_s * rate))
    end = start + max(2, int(round(average_s * rate)))
    window = [t for t in link.telemetry_through(end, timeout=wall) if start < t.tick <= end]
    faulted = [t for t in window if t.mode == pm.Mode.FAULT]
    if faulted:
        raise CalibrationError(f"the board latched a fault ({fault_names(faulted[0].faults)}) while measuring; "
                               "clear it (the loads within the converter's range) and start again")
    if len(window) < 2:
        raise CalibrationError(f"too little telemetry from {link.name} to average ({len(window)} frames)")
    counts = np.array([t.gauge_q2 for t in window], float) / 4.0
    tension = np.array([t.tension_mN for t in window], float) / 1000.0
    return Reading(counts.mean(axis=0), counts.std(axis=0), tension.mean(axis=0), len(window), window[0].tick,
                   window[-1].tick)


def _check_mode(hello: pm.HelloReply, link: Link, doing: str) -> None:
    if hello.mode not in [int(m) for m in CALIBRATE_MODES]:
        mode = pm.Mode(hello.mode).name.lower() if hello.mode in pm.Mode._value2member_map_ else str(hello.mode)
        raise CalibrationError(f"the board is in {mode} mode, whose motion follows the gauges: switch it to idle "
                               f"(host run idle --port {link.name}) before {doing}")


# --------------------------------------------------------------------------- who hangs the loads
class PromptRig:
    """A person at the bench: hangs each load when asked and presses Enter, or (no planned loads) types each load."""

    def __init__(self, gravity: float = STANDARD_GRAVITY, ask=input, say=print):
        self.gravity, self._ask, self._say = gravity, ask, say

    def _input(self, prompt: str) -> str:
        try:
            return self._ask(prompt)
        except EOFError:
            raise CalibrationError("no answer on standard input: run this at a terminal, or answer each prompt "
                                   "with a line (Enter)") from None

    def begin(self) -> None:
        self._say("Unhook each cable from the robot (or slacken it fully), so only the load you hang pulls its gauge; "
                  "hang masses straight down, or pull with a spring scale held steady.")

    def planned(self, cable: int, load: Load) -> None:
        self._input(f"hang {load} on cable {cable + 1}, let it settle, then press Enter: ")

    def asked(self, cable: int) -> Load | None:
        while True:
            text = self._input(f"cable {cable + 1}: the load hanging now (e.g. 5N, 0.5kg), or Enter alone when done: ")
            if not text.strip():
                return None
            try:
                return parse_load(text, self.gravity)
            except ValueError as exc:
                self._say(f"  {exc}")

    def done(self, cable: int) -> None:
        self._say(f"take the load off cable {cable + 1}")

    def unloaded(self) -> None:
        """tare: the person unhooked or slackened every cable before running it."""

    def end(self) -> None:
        pass


class SimulatedRig:
    """SITL's bench (host.firmware.sitl.GaugeRig): the simulator unhooks the cables and hangs each load on its gauge itself;
    with no planned loads it asks for them like a person would be asked, and hangs what is typed."""

    def __init__(self, sitl, prompt: PromptRig | None = None, loads=None):
        from host.firmware.sitl import GaugeRig

        if loads is None and not isinstance(sitl.scenario, GaugeRig):
            raise CalibrationError("this SITL has no calibration bench (start it with host.firmware.sitl.GaugeRig)")
        self.loads = sitl.scenario.loads_N if loads is None else loads
        self.prompt = prompt or PromptRig()

    @classmethod
    def remote(cls, port: str, prompt: PromptRig | None = None, cables: int = 3) -> "SimulatedRig":
        """The bench of the `host sitl` board on `port` (of `cables`, as its handshake says), in another process
        (host.firmware.sitl_bench)."""
        from host.firmware.sitl_bench import BenchClient, BenchError

        try:
            return cls(None, prompt, _RemoteLoads(BenchClient(port), cables))
        except BenchError as exc:
            raise CalibrationError(str(exc)) from None

    def begin(self) -> None:
        self.loads[:] = 0.0

    def planned(self, cable: int, load: Load) -> None:
        self.loads[cable] = load.newtons

    def asked(self, cable: int) -> Load | None:
        load = self.prompt.asked(cable)
        if load is not None:
            self.loads[cable] = load.newtons
        return load

    def done(self, cable: int) -> None:
        self.loads[cable] = 0.0

    def unloaded(self) -> None:
        self.loads[:] = 0.0

    def end(self) -> None:
        self.loads[:] = np.nan  # back on the robot


class _RemoteLoads:
    """The loads on a `host sitl` board's gauges, as SimulatedRig sets them (loads[k] = x, loads[:] = x): each
    change is sent to the board's bench at once."""

    def __init__(self, client, cables: int):
        self._client = client
        self._loads = np.full(cables, np.nan)

    def __setitem__(self, index, value) -> None:
        from host.firmware.sitl_bench import BenchError

        self._loads[index] = value
        try:
            self._client.set_loads(self._loads)
        except (BenchError, OSError, ValueError) as exc:
            raise CalibrationError(f"the simulated bench: {exc}") from None


# --------------------------------------------------------------------------- calibration
@dataclass
class Point:
    cable: int
    load: Load
    reading: Reading


@dataclass
class CableFit:
    cable: int
    loads_N: np.ndarray
    counts: np.ndarray  # this cable's reading at each of its loads
    sd_counts: np.ndarray
    counts_per_N: float | None  # None: no line (fewer than 2 distinct loads)
    zero_counts: float | None
    residual_counts: np.ndarray
    problems: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    @property
    def residual_N(self) -> np.ndarray:
        return self.residual_counts / self.counts_per_N if self.counts_per_N else np.full(len(self.counts), np.nan)

    def as_dict(self) -> dict:
        fitted = self.counts_per_N is not None
        return {"cable": self.cable + 1, "gain_counts_per_newton": self.counts_per_N, "zero_counts": self.zero_counts,
                "rms_residual_N": float(np.sqrt(np.mean(self.residual_N ** 2))) if fitted else None,
                "max_residual_N": float(np.max(np.abs(self.residual_N))) if fitted else None,
                "points": [{"load_N": float(x), "counts": float(y), "sd_counts": float(s), "residual_counts": float(r)}
                           for x, y, s, r in zip(self.loads_N, self.counts, self.sd_counts, self.residual_counts)],
                "problems": self.problems, "warnings": self.warnings}


def _line(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """(zero, slope) of the least-squares line y = zero + slope x."""
    a = np.column_stack([np.ones_like(x), x])
    (zero, slope), *_ = np.linalg.lstsq(a, y, rcond=None)
    return float(zero), float(slope)


def fit_cable(cable: int, points: list[Point], adc_max: int, max_residual_N: float | None = None) -> CableFit:
    """Gain and zero of one cable from its points, with what is wrong with them (problems refuse the fit)."""
    name = f"cable {cable + 1}"
    x = np.array([p.load.newtons for p in points], float)
    counts = (np.array([p.reading.counts for p in points], float) if points else np.zeros((0, cable + 1)))
    y, sd = counts[:, cable], np.array([p.reading.sd_counts[cable] for p in points], float)
    fit = CableFit(cable, x, y, sd, None, None, np.zeros(len(x)))
    distinct = len(np.unique(np.round(x, 9)))
    if distinct < MIN_DISTINCT_LOADS:
        fit.problems.append(f"{name}: {distinct} distinct load{'s' if distinct != 1 else ''}; at least "
                            f"{MIN_DISTINCT_LOADS} are needed (two fix a line and leave nothing to check it by)")
    for p, v in zip(points, y):
        if v <= 0.5 or v >= adc_max - 0.5:
            fit.problems.append(f"{name} at {p.load}: the reading sits at the converter's rail ({v:.0f} counts) and "
                                "says nothing about the load; leave that load out, or change the amplifier's zero or gain")
    for p, s in zip(points, sd):
        if s > UNSTEADY_COUNTS:
            fit.warnings.append(f"{name} at {p.load}: the reading wandered (sd {s:.1f} counts): a load still swinging?")
    if distinct < 2:
        return fit
    zero, slope = _line(x, y)
    span = float(x.max() - x.min())
    response = slope * span
    if abs(response) < MIN_RESPONSE_COUNTS:
        moved = [(j, _line(x, counts[:, j])[1] * span) for j in range(counts.shape[1]) if j != cable]
        other = max(moved, key=lambda m: abs(m[1]))
        if abs(other[1]) >= MIN_RESPONSE_COUNTS:
            fit.problems.append(f"{name}: its gauge did not answer its loads ({response:+.1f} counts over {span:g} N); "
                                f"channel {other[0] + 1} did ({other[1]:+.0f} counts): the gauges are on other inputs "
                                "than their cables (host doctor checks the wiring)")
        else:
            fit.problems.append(f"{name}: its reading did not change with its loads ({response:+.1f} counts over "
                                f"{span:g} N): a dead gauge or amplifier, or the load is not on this cable")
        return fit
    if slope < 0:
        fit.problems.append(f"{name}: its reading falls as its load rises ({slope:.2f} counts per N): the bridge or "
                            "amplifier inputs are wired the other way round")
        return fit
    fit.counts_per_N, fit.zero_counts = slope, zero
    fit.residual_counts = y - (zero + slope * x)
    limit = max_residual_N if max_residual_N is not None else max(MIN_RESIDUAL_N, RESIDUAL_SHARE * span)
    worst = int(np.argmax(np.abs(fit.residual_N)))
    if distinct >= MIN_DISTINCT_LOADS and abs(fit.residual_N[worst]) > limit:
        fit.problems.append(f"{name}: the reading at {points[worst].load} lies {abs(fit.residual_N[worst]):.2f} N off "
                            f"the fitted line (limit {limit:.2f} N): a load mislabelled, a cable rubbing, or an "
                            "amplifier beyond its linear range; repeat that load")
    return fit


@dataclass
class GaugeCalibration:
    before: BoardCalibration
    points: list[Point]
    fits: list[CableFit]
    after: BoardCalibration | None = None  # what the board reports once saved

    @property
    def problems(self) -> list[str]:
        return [p for f in self.fits for p in f.problems]

    @property
    def warnings(self) -> list[str]:
        return [w for f in self.fits for w in f.warnings]

    def as_dict(self) -> dict:
        return {"board_before": self.before.describe(), "cables": [f.as_dict() for f in self.fits],
                "problems": self.problems, "warnings": self.warnings, "saved": self.after is not None,
                "board_after": self.after.describe() if self.after else None}


def calibrate_gauges(link: Link, rig, loads: list[Load] | None = None, settle_s: float = 1.0, average_s: float = 2.0,
                     max_residual_N: float | None = None, say=print) -> GaugeCalibration:
    """Each cable in turn: its loads (planned, or asked for when `loads` is None) hung by `rig`, the reading averaged
    at each; then a line per cable. The board is not changed (save_calibration writes the result)."""
    if loads is not None:
        try:
            check_planned(loads)
        except ValueError as exc:
            raise CalibrationError(str(exc)) from None
    hello = link.handshake()
    _check_mode(hello, link, "calibrating")
    before = board_calibration(hello)
    cables = range(int(hello.cables))  # every cable of the board, one after the other
    points: list[Point] = []
    rig.begin()
    try:
        for cable in cables:
            while True:
                if loads is not None:
                    done = sum(p.cable == cable for p in points)
                    if done == len(loads):
                        break
                    load = loads[done]
                    rig.planned(cable, load)
                else:
                    load = rig.asked(cable)
                    if load is None:
                        break
                reading = read_gauges(link, settle_s, average_s)
                points.append(Point(cable, load, reading))
                say(f"cable {cable + 1}, {load}: {reading.counts[cable]:.2f} counts (sd {reading.sd_counts[cable]:.2f})")
            rig.done(cable)
    finally:
        rig.end()
    fits = [fit_cable(c, [p for p in points if p.cable == c], before.adc_max, max_residual_N) for c in cables]
    return GaugeCalibration(before, points, fits)


def save_calibration(link: Link, cal: GaugeCalibration, rail_low: int | None = None) -> BoardCalibration:
    """Write a clean fit to the board and store it (set_params of the gauge group, save); returns what the board
    then reports. rail_low: the low railed threshold for every cable (default: half of each zero)."""
    if cal.problems:
        raise CalibrationError(cal.problems[0])
    gain, offset = calibration_q16([f.counts_per_N for f in cal.fits], [f.zero_counts for f in cal.fits])
    low = _low_rails([f.zero_counts for f in cal.fits], rail_low)
    _check_rails(low, cal.before.rail_high)
    request(link, gauge_message(gain, offset, low, cal.before.rail_high, save=True), "saving the calibration")
    after = board_calibration(link.handshake())
    if after.gain_q16 != gain or after.offset_q16 != offset or after.rail_low != low:
        raise CalibrationError("the board reports another calibration than the one it was sent")
    cal.after = after
    return after


def _check_rails(low, high) -> None:
    for k, (lo, hi) in enumerate(zip(low, high)):
        if lo >= hi:
            raise CalibrationError(f"cable {k + 1}: a low railed threshold of {lo} counts is not below the high one "
                                   f"({hi})")


def rail_warnings(cal: GaugeCalibration, rail_low: int | None = None) -> list[str]:
    """The cables whose low railed check a save switches off (zero at the rail)."""
    if any(f.zero_counts is None for f in cal.fits):
        return []
    zeros = [f.zero_counts for f in cal.fits]
    return _rail_warnings(zeros, _low_rails(zeros, rail_low))


def calibration_table(cal: GaugeCalibration) -> list[str]:
    lines = [f"{'cable':>5} {'load':>18} {'reading [counts]':>17} {'sd':>6} {'residual [counts]':>18} {'[N]':>7}"]
    for f in cal.fits:
        res_n = f.residual_N
        for p, y, s, r, rn in zip([p for p in cal.points if p.cable == f.cable], f.counts, f.sd_counts,
                                  f.residual_counts, res_n):
            lines.append(f"{f.cable + 1:>5} {str(p.load):>18} {y:>17.2f} {s:>6.2f} {r:>18.2f} {rn:>7.3f}")
    lines.append("")
    lines.append(f"{'cable':>5} {'gain [counts/N]':>16} {'zero [counts]':>14} {'rms resid. [N]':>15} "
                 f"{'max resid. [N]':>15} {'board now [counts/N, counts]':>30}")
    for f in cal.fits:
        now = f"{cal.before.counts_per_N[f.cable]:.3f}, {cal.before.zero_counts[f.cable]:.2f}"
        if f.counts_per_N is None:
            lines.append(f"{f.cable + 1:>5} {'-':>16} {'-':>14} {'-':>15} {'-':>15} {now:>30}")
            continue
        d = f.as_dict()
        lines.append(f"{f.cable + 1:>5} {f.counts_per_N:>16.3f} {f.zero_counts:>14.2f} {d['rms_residual_N']:>15.3f} "
                     f"{d['max_residual_N']:>15.3f} {now:>30}")
    return lines


# --------------------------------------------------------------------------- tare
@dataclass
class TareResult:
    before: BoardCalibration
    after: BoardCalibration
    unloaded: Reading  # the gauges just before the tare
    check: Reading  # and after it: the tensions should now read 0
    saved: bool
    warnings: list[str]

    def as_dict(self) -> dict:
        return {"board_before": self.before.describe(), "board_after": self.after.describe(),
                "unloaded_counts": [float(v) for v in self.unloaded.counts],
                "unloaded_sd_counts": [float(v) for v in self.unloaded.sd_counts],
                "tension_after_N": [float(v) for v in self.check.tension_N], "saved": self.saved,
                "warnings": self.warnings}

    def table(self) -> list[str]:
        lines = [f"{'cable':>5} {'zero before [counts]':>21} {'zero now [counts]':>18} {'change [N]':>11} "
                 f"{'tension now [N]':>16} {'low rail [counts]':>18}"]
        for k in range(len(self.after.zero_counts)):
            change = (self.after.zero_counts[k] - self.before.zero_counts[k]) / self.after.counts_per_N[k]
            lines.append(f"{k + 1:>5} {self.before.zero_counts[k]:>21.2f} {self.after.zero_counts[k]:>18.2f} "
                         f"{change:>11.3f} {self.check.tension_N[k]:>16.3f} {self.after.rail_low[k]:>18}")
        return lines


def tare(link: Link, rig, log2_samples: int = 14, rail_low: int | None = None, save: bool = False,
         settle_s: float = 0.5, check_s: float = 0.5) -> TareResult:
    """Zero every cable's offset from the board's own raw samples (cables unloaded), then set the low railed
    thresholds from the new zeros, and with `save` store both (the gains and the motion settings stay)."""
    if not 0 <= log2_samples <= 16:
        raise CalibrationError(f"the board averages 2^0 to 2^16 samples, not 2^{log2_samples}")
    hello = link.handshake()
    _check_mode(hello, link, "taring")
    before = board_calibration(hello)
    rig.unloaded()
    try:
        unloaded = read_gauges(link, settle_s, check_s)
        request(link, pm.Tare(log2_samples=log2_samples), "taring")
        start = link.wait_telemetry(1)[-1].tick
        per_tick = max(1, hello.sample_rate_hz // hello.control_rate_hz)
        link.telemetry_through(start + -(-(1 << log2_samples) // per_tick) + 2, timeout=10.0 + (1 << log2_samples) / 1e3)
        tared = board_calibration(link.handshake())
        low = _low_rails(tared.zero_counts, rail_low)
        _check_rails(low, tared.rail_high)
        request(link, gauge_message(tared.gain_q16, tared.offset_q16, low, tared.rail_high, save),
                "saving the tare" if save else "setting the low railed thresholds")
        after = board_calibration(link.handshake())
        check = read_gauges(link, 0.1, check_s)
    finally:
        rig.end()
    warnings = _rail_warnings(after.zero_counts, after.rail_low)
    warnings += [f"cable {k + 1}'s reading moved while taring (sd {s:.1f} counts): was it loaded or still swinging?"
                 for k, s in enumerate(unloaded.sd_counts) if s > UNSTEADY_COUNTS]
    shift_N = (after.zero_counts - before.zero_counts) / before.counts_per_N
    warnings += [f"the tare moved cable {k + 1}'s zero by {v:+.1f} N: was the cable unhooked? With it loaded, every "
                 f"tension from now on reads {abs(v):.1f} N {'low' if v > 0 else 'high'}"
                 for k, v in enumerate(shift_N) if abs(v) > TARE_SHIFT_N]
    return TareResult(before, after, unloaded, check, save, warnings)
