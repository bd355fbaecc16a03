"""Software in the loop: the native firmware build runs the application against a plant, lock-stepped.

The plant is the built-in simulator unless another is given: any Plant that is also a host.plant.AnalogGauges
(it says what analogue level its gauges give, in ADC counts). Each control tick the plant's analogue gauge signal
becomes 20 kHz raw ADC samples (interpolated across the
tick, white noise of the configured rms, rounded and clamped to 12 bits) that go to the firmware; its servo command
comes back and drives the next tick. The firmware's serial protocol is on a pseudo-terminal (native build) or a
TCP port (the STM32 image under QEMU, host/firmware/qemu.py), so host commands connect with pyserial exactly as to a
board. Time is the simulator's: runs are faster than real time, and in collect mode the firmware waits for the
host's setpoints instead of missing its deadline.
"""

from __future__ import annotations

import os
import subprocess
import threading
import tty
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from host.plant import AnalogGauges
from host.sim import SimulatedRobot, load_config
from host.sim.sensor import raw_samples

from host.limits import SAMPLE_RATE_HZ

def reply_bytes(cables: int) -> int:
    """A tick's reply from the firmware: an int32 command (nm) per cable, u8 mode, u16 faults."""
    return 4 * cables + 3
NO_PULSE = -2 ** 31  # a reply's command when the servos get no pulses


class SitlError(RuntimeError):
    pass


@dataclass(frozen=True)
class Wiring:
    """The board's wiring to the robot ([wiring] in the robot config): which ADC channel each gauge is on, channels
    stuck at a constant reading, servos turning the other way. The default is wired as labelled, and changes nothing."""

    channel: tuple = (0, 1, 2)       # ADC channel (0-based) of cable k's gauge
    stuck: tuple = (-1, -1, -1)      # raw counts of each ADC channel, -1: it reads its gauge
    direction: tuple = (1, 1, 1)     # -1: servo k's command turns its cable the other way about `pivot_mm`
    pivot_mm: tuple = (0.0, 0.0, 0.0)

    @classmethod
    def straight(cls, cables: int) -> "Wiring":
        """`cables` gauges and servos wired as labelled."""
        n = int(cables)
        return cls(tuple(range(n)), (-1,) * n, (1,) * n, (0.0,) * n)

    @classmethod
    def from_config(cls, cfg) -> "Wiring":
        from host.sim.robot import home_cables

        return cls(tuple(int(c) - 1 for c in cfg.si("wiring.gauge_channel")),
                   tuple(int(v) for v in cfg.si("wiring.stuck_counts")),
                   tuple(int(v) for v in cfg.si("wiring.servo_direction")), tuple(home_cables(cfg)))

    @property
    def default(self) -> bool:
        n = len(self.channel)
        return self.channel == tuple(range(n)) and self.stuck == (-1,) * n and self.direction == (1,) * n

    def channels(self, raw: np.ndarray) -> np.ndarray:
        """Per-cable raw samples (samples, cables) as the ADC channels read them."""
        if self.default:
            return raw
        out = np.empty_like(raw)
        out[:, list(self.channel)] = raw
        for c, counts in enumerate(self.stuck):
            if counts >= 0:
                out[:, c] = counts
        return out

    def cables(self, command_mm: np.ndarray) -> np.ndarray:
        """Where the servos put the cables (mm) for the firmware's commands."""
        if self.direction == (1,) * len(self.direction):
            return command_mm
        pivot = np.asarray(self.pivot_mm)
        return pivot + np.asarray(self.direction) * (command_mm - pivot)


@dataclass
class Scenario:
    """What happens to the robot outside the firmware's control: insertion stage, tip force, obstacles."""

    def inputs(self, tick: int) -> tuple[float | None, np.ndarray | None]:
        return None, None

    def record(self, tick: int, samples, command_nm: np.ndarray, mode: int, faults: int) -> None:
        pass

    def overrun(self, tick: int) -> bool:
        """Whether the board reports this tick as started late (fault injection; never on the simulator)."""
        return False

    def gauge_tension(self, tick: int, tension_N: np.ndarray) -> np.ndarray:
        """The tension (N) each gauge carries: the robot's cable tension, unless something else pulls the gauge."""
        return tension_N


@dataclass
class GaugeRig(Scenario):
    """A calibration bench: a cable unhooked from the robot with a known load hung on its gauge (a mass, or a
    spring scale held steady), which then reads that load alone. loads_N per cable, NaN for a cable still on the
    robot; host/board/gauges.py's SimulatedRig sets them as `host calibrate gauges` and `host tare` go."""

    loads_N: np.ndarray | None = None  # None: every cable still on the robot

    def gauge_tension(self, tick, tension_N):
        if self.loads_N is None:
            return tension_N
        return np.where(np.isnan(self.loads_N), tension_N, self.loads_N)


@dataclass
class Trace(Scenario):
    """Keeps the simulator's ground truth of every tick (for tests and experiments): tick, true tension, external
    tension, contact force, tip, the firmware's command (mm), mode, faults, actual cable take-up (mm)."""

    rows: list = field(default_factory=list)

    def record(self, tick, samples, command_nm, mode, faults):
        self.rows.append((tick, samples.tension_true[0].copy(), samples.tension_external[0].copy(),
                          float(samples.contact_force[0]), samples.tip[0].copy(), command_nm / 1e6, mode, faults,
                          samples.cable[0].copy()))


class Sitl:
    """Start with `with Sitl() as s:`; connect a Link to `s.port`. `s.robot` is the plant.

    Free-running by default: the simulation goes as fast as it can and host messages take effect at whatever
    tick they arrive. Paced (`paced=True`, then `attach(link)`): it runs only the ticks `advance` grants, and
    every message the link has written is handed to the firmware before the next tick, so a run is a function of
    the seed and of the host's script alone: deterministic to the bit.
    """

    def __init__(self, program: str | Path | None = None, rate_hz: int = 100, seed: int = 0, config=None,
                 flash: str | Path | None = None, scenario: Scenario | None = None, wait_ms: int = 2000,
                 paced: bool = False, qemu: bool = False, plant=None, calibrate: bool = True):
        """qemu: run the STM32F405 image (`program` is its ELF, default the cross-built QEMU env) under
        qemu-system-arm instead of the native build; its protocol port is then a `socket://` URL.
        plant: the robot behind the firmware (default: the built-in simulator with `config` and `seed`), a Plant
        that is a host.plant.AnalogGauges, running at `rate_hz`; wired as labelled unless it is the simulator.
        calibrate: a board whose gauges were never calibrated (none stored in its flash) gets the plant's own
        calibration over the protocol before this returns and stores it, as a calibration bench would
        (`calibration` says in one line what the board now reads with; None when not asked); False: it comes up as
        a new board, which refuses compliant mode until `host calibrate gauges` or `host tare`."""
        if SAMPLE_RATE_HZ % rate_hz:
            raise SitlError(f"the control rate must divide {SAMPLE_RATE_HZ} Hz, got {rate_hz}")
        self.rate_hz = rate_hz
        self.per_tick = SAMPLE_RATE_HZ // rate_hz
        if plant is None:
            plant = SimulatedRobot(config or load_config(), seed=seed, control_rate_hz=rate_hz)
        elif config is not None:
            raise SitlError("give SITL a plant or a simulator configuration, not both")
        if not isinstance(plant, AnalogGauges):
            raise SitlError(f"{type(plant).__name__} cannot run in SITL: it does not give its gauges' analogue "
                            "level (host.plant.AnalogGauges: gauge_counts, gauge_noise_counts, adc_bits)")
        if abs(plant.rate_hz - rate_hz) > 1e-9:
            raise SitlError(f"the plant runs at {plant.rate_hz:g} Hz, SITL at {rate_hz} Hz")
        self.robot = plant
        self.scenario = scenario or Scenario()
        self.rng = np.random.default_rng([seed, 7])
        self.noise_counts = float(plant.gauge_noise_counts)
        self.adc_max = 2 ** int(plant.adc_bits) - 1
        self.cables = len(plant.home_cables())  # the firmware build must drive as many (its compile-time count)
        self.wiring = (Wiring.from_config(plant.config) if isinstance(plant, SimulatedRobot)
                       else Wiring.straight(self.cables))
        self._reply_bytes = reply_bytes(self.cables)
        if isinstance(self.scenario, GaugeRig) and self.scenario.loads_N is None:
            self.scenario.loads_N = np.full(self.cables, np.nan)  # the bench: every cable on the robot
        if qemu:
            if flash is not None:
                raise SitlError("the QEMU image keeps its flash in RAM: --flash is for the native build")
            from host.firmware.qemu import QemuHil, default_image

            self.firmware = QemuHil(program if program is not None else _built(default_image, self.cables), rate_hz)
        else:
            if program is None:
                from host.firmware.pio import build, env_for

                program = _built(lambda n: build(env_for("native", n)), self.cables)
            self.firmware = NativeFirmware(program, rate_hz, 0 if paced else wait_ms, flash)
        self._check_cables()
        self.port = self.firmware.port
        self.tick = 0
        self.command_mm = self.robot.home_cables()
        self.mode = 0
        self.faults = 0
        self.pulses = False  # whether the firmware drove the servos in the last tick
        self._analog = self._analog_now(self.robot.step(self.command_mm[None]))
        self._stop = threading.Event()
        self.paced = paced
        self._granted = 0
        self._tick_cond = threading.Condition()
        self._link = None
        self._written_before = 0  # bytes earlier paced links wrote: the firmware counts all it received
        self.error: str | None = None
        self._thread = threading.Thread(target=self._run, name="sitl", daemon=True)
        self._thread.start()
        self.calibration: str | None = None
        if calibrate:
            try:
                self.calibration = self._calibrate_from_plant()
            except Exception as exc:
                said = self.firmware.error_text() if self.error is None and not self._thread.is_alive() else self.error
                self.close()
                if said or not isinstance(exc, SitlError):
                    raise SitlError(said or f"calibrating the simulated board: {exc}") from None
                raise
            except BaseException:
                self.close()
                raise

    def _check_cables(self) -> None:
        """The firmware's first record is its build's cable count: a build of another count than the plant's would
        read every later record at the wrong size, so it is refused here, in one line."""
        said = self.firmware.recv(4)
        if len(said) != 4:
            text = self.firmware.error_text()
            self.firmware.close()
            raise SitlError(text or "the firmware ended before its first record")
        built = int.from_bytes(said, "little")
        if built != self.cables:
            self.firmware.close()
            raise SitlError(f"the firmware build drives {built} cables, the plant {self.cables}: give the build of "
                            f"its count (platformio.ini's envs, host.firmware.pio.env_for)")

    def _calibrate_from_plant(self) -> str | None:
        """Give a board that knows no calibration the plant's (describe()["calibration"]); a one-line account."""
        from host.protocol.commands import gauge_message, gauge_q16, request
        from host.protocol.link import Link

        with Link(self.port) as link:
            if self.paced:
                self.attach(link)
            hello = link.handshake()
            if hello.gauges_set:
                return "the gauges' calibration stored in its flash"  # it stands, as on a board
            stated = self.robot.describe().get("calibration") or {}
            gains, zeros = stated.get("gain_counts_per_newton"), stated.get("offset_counts")
            if gains is None or zeros is None:
                raise SitlError(f"{type(self.robot).__name__} states no gauge calibration (describe()['calibration'] "
                                "needs gain_counts_per_newton and offset_counts), so SITL cannot calibrate its board")
            try:
                gain, offset = gauge_q16(gains, zeros)
            except ValueError as exc:
                raise SitlError(f"the plant's gauge calibration: {exc}") from None
            # the railed thresholds stay the board's own (its defaults, on a board never calibrated)
            request(link, gauge_message(gain, offset, hello.rail_low_counts, hello.rail_high_counts, save=True),
                    "calibrating the simulated gauges")
        return ("gauges calibrated from the plant: " + ", ".join(f"{float(g):g} counts/N at {float(z):g} counts"
                                                                for g, z in zip(gains, zeros)))

    def _analog_now(self, samples) -> np.ndarray:
        return self.robot.gauge_counts(self.scenario.gauge_tension(self.tick, samples.tension_true[0]))

    def _raw(self, analog: np.ndarray) -> np.ndarray:
        raw = raw_samples(self._analog, analog, self.per_tick, self.noise_counts, self.rng, self.adc_max)[0]
        return self.wiring.channels(raw)

    def attach(self, link) -> None:
        """Pace this link's messages: each write is followed by one tick that hands them to the firmware."""
        if self._link is not None and self._link is not link:
            self._written_before += self._link.bytes_written
        self._link = link
        link.after_write = lambda: self.advance(1)

    def advance(self, ticks: int, timeout: float = 60.0) -> None:
        """Paced mode: run `ticks` more ticks and return when they are done. `timeout` is how long the ticks may
        stop advancing, not how long they may take: a loaded machine runs them slower."""
        with self._tick_cond:
            target = self.tick + self._granted + ticks
            self._granted += ticks
            self._tick_cond.notify_all()
            seen = self.tick
            while not (self.tick >= target or self.error is not None):
                if not self._tick_cond.wait_for(lambda: self.tick != seen or self.error is not None, timeout):
                    raise SitlError(f"SITL did not advance for {timeout:g} s (tick {self.tick} of {target})")
                seen = self.tick
        if self.error:
            raise SitlError(self.error)

    def _run(self) -> None:
        firmware = self.firmware
        try:
            while not self._stop.is_set():
                if self.paced:
                    with self._tick_cond:
                        while self._granted == 0 and not self._stop.is_set():
                            self._tick_cond.wait(0.1)
                        if self._stop.is_set():
                            break
                        self._granted -= 1
                expected = 0xFFFFFFFF
                if self.paced:
                    written = self._link.bytes_written if self._link is not None else 0
                    expected = (self._written_before + written) & 0xFFFFFFFF
                stage, tip_force = self.scenario.inputs(self.tick)
                samples = self.robot.step(self.wiring.cables(self.command_mm)[None], stage=stage, tip_force=tip_force)
                analog = self._analog_now(samples)
                flags = 1 if self.scenario.overrun(self.tick) else 0
                firmware.send(np.array([expected, flags], "<u4").tobytes() + self._raw(analog).tobytes())
                self._analog = analog
                reply = firmware.recv(self._reply_bytes)
                if len(reply) != self._reply_bytes:
                    raise SitlError("the firmware process ended")
                n = self.cables
                command = np.frombuffer(reply[:4 * n], "<i4").astype(np.int64)
                # INT32_MIN: no pulse (the firmware knows no home yet); a geared servo without pulses stays put
                self.pulses = not np.all(command == NO_PULSE)
                if not self.pulses:
                    command = np.round(self.command_mm * 1e6).astype(np.int64)
                self.mode = reply[4 * n]
                self.faults = int.from_bytes(reply[4 * n + 1:4 * n + 3], "little")
                self.scenario.record(self.tick, samples, command, self.mode, self.faults)
                self.command_mm = command / 1e6
                with self._tick_cond:
                    self.tick += 1
                    self._tick_cond.notify_all()
        except (BrokenPipeError, OSError, ValueError, SitlError) as exc:  # ValueError: closed by close()
            if not self._stop.is_set():
                self.error = firmware.error_text() or str(exc)
                with self._tick_cond:
                    self._tick_cond.notify_all()

    def close(self) -> None:
        self._stop.set()
        self.firmware.close()
        self._thread.join(timeout=5)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _built(make, cables: int):
    """make(cables): the firmware build for a plant of `cables` cables; SitlError in one line when there is none."""
    try:
        return make(cables)
    except ValueError as exc:
        raise SitlError(f"a plant of {cables} cables: {exc}") from None


class NativeFirmware:
    """The native build's `program sitl`: sensor/servo records on its stdin/stdout, the protocol on a pty."""

    def __init__(self, program, rate_hz: int, wait_ms: int, flash):
        master, slave = os.openpty()
        tty.setraw(slave)
        self._slave = slave  # held open so the pty survives while no client is connected
        self.port = os.ttyname(slave)
        args = [str(program), "sitl", "--serial-fd", str(master), "--rate", str(rate_hz), "--wait-ms", str(wait_ms)]
        if flash is not None:
            args += ["--flash", str(flash)]
        self.proc = subprocess.Popen(args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     pass_fds=(master,))
        os.close(master)

    def send(self, data: bytes) -> None:
        self.proc.stdin.write(data)
        self.proc.stdin.flush()

    def recv(self, n: int) -> bytes:
        return self.proc.stdout.read(n)

    def error_text(self) -> str:
        """What the firmware said on its way out ("" while it runs). Called once its pipes have closed, when it
        may not have exited yet: a moment is allowed for that, so that its last line is not lost to the race."""
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            return ""
        return self.proc.stderr.read().decode(errors="replace").strip()

    def close(self) -> None:
        try:
            self.proc.stdin.close()
        except OSError:
            pass
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        os.close(self._slave)
