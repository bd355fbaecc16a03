"""`host doctor`: a wiring and sanity check of a board and its robot, run from idle mode before anything else.

What it checks, in order, and why a bench needs each:
- the handshake: a model to run, weight slots without a torn or refused upload, the home pose inside the model's
  training region (the controller will not go outside it);
- the servos: on at a home pose (a board with none stored sends no pulses), no longer ramping there;
- the gauges at rest, servos at home: a channel reading a constant (a dead gauge, a broken wire: real signals
  always dither by an ADC count or two), one past its railed thresholds (a saturated or unpowered amplifier), one
  that is noisy, a cable with no tension at home; the calibration in force;
- the control loop from telemetry: its work per tick against the tick's length, and ticks that started late;
- each servo in turn, a small take-up and let-out about home through collect mode: its own gauge, and only that
  one, must answer, with the right sign (taking up a cable raises its tension). A gauge that answers for another
  cable is a swapped connector; a tension that falls on take-up is a servo turning the other way.

The servo test moves at most `excursion_mm` from home, slowly, and stops (back to idle, whose ramp takes the cables
home) as soon as a tension rises more than `max_rise_N` above its value at rest; the firmware's own over-tension
limit stays in force.
"""

from __future__ import annotations

import math
import queue
import time
from dataclasses import dataclass, field

import numpy as np

from host.protocol import messages as pm
from host import limits
from host.protocol.commands import (DEFAULT_SLACK_N, board_region, fault_names, outside_region, set_mode,
                                    setpoint_ticks_per_frame)
from host.protocol.link import Link, LinkError, slot_report, slot_states, version_text

# the firmware's default calibration (app.cpp default_params: the simulator's nominal amplifier): a board that
# still carries it has not been calibrated
DEFAULT_GAIN_Q16 = 20 << 16
DEFAULT_OFFSET_Q16 = 200 << 16
NOISE_SPACING_S = 0.02  # rest readings this far apart are nearly independent after the gauge filter
AHEAD = 20  # ticks queued ahead of the firmware: an abort takes back at most this much


class DoctorError(RuntimeError):
    """The check could not run at all (no telemetry, the link failed); one line."""


@dataclass
class DoctorSettings:
    excursion_mm: float = 0.4      # take-up and let-out about home, per cable
    speed_mm_s: float = 2.0        # slow: a hobby servo follows it closely
    settle_s: float = 0.5          # hold at each end; the second half is measured
    rest_s: float = 2.0            # the rest window
    boot_settle_s: float = 2.0     # the servos drive home at power-on: the rest window starts after this much
    min_response_N: float = 0.5    # smallest change that counts as a gauge answering (the sim's robot: ~4 N)
    noise_limit_N: float = 0.1     # rms at rest (the sim's gauges: ~0.005 N)
    slack_N: float = DEFAULT_SLACK_N  # below it at home a cable carries no tension (the firmware's slack default)
    max_rise_N: float = 10.0       # a test stops when a tension rises this much above rest
    loop_limit: float = 0.8        # of a tick: above it a loop has no margin left
    telemetry_timeout_s: float = 3.0


@dataclass
class Report:
    rows: list = field(default_factory=list)      # (check, result, verdict) for the table
    problems: list = field(default_factory=list)  # one line each
    notes: list = field(default_factory=list)     # worth knowing, not a failure
    data: dict = field(default_factory=dict)      # the numbers, for --json

    def row(self, check: str, result: str, verdict: str = "ok") -> None:
        self.rows.append((check, result, verdict))

    def problem(self, check: str, result: str, line: str) -> None:
        self.rows.append((check, result, "PROBLEM"))
        self.problems.append(line)

    def as_dict(self) -> dict:
        return {"ok": not self.problems, "problems": self.problems, "notes": self.notes,
                "checks": [{"check": c, "result": r, "verdict": v} for c, r, v in self.rows], **self.data}


def _name(enum, value) -> str:
    """An enum value's name in lower case (the number, from a newer firmware)."""
    return enum(value).name.lower() if value in enum._value2member_map_ else str(value)


class _Abort(Exception):
    """A servo test stopped for safety, with the problem line."""


class Doctor:
    def __init__(self, link: Link, settings: DoctorSettings | None = None, clear_fault: bool = False,
                 port: str | None = None):
        """port: the board's name in advice lines (default the link's)."""
        self.link = link
        self.port = port or link.name
        self.s = settings or DoctorSettings()
        self.clear_fault = clear_fault
        self.hello = link.hello or link.handshake()
        self.cables = int(self.hello.cables)  # every per-channel check and servo test covers the board's count
        self.rate = float(self.hello.control_rate_hz)
        self.report = Report()
        self._frames = link.subscribe()
        self._loop: list[int] = []
        self._overruns: list[int] = []

    # ------------------------------------------------------------------ telemetry
    def _next(self) -> pm.Telemetry:
        try:
            t = self._frames.get(timeout=self.s.telemetry_timeout_s)
        except queue.Empty:
            raise DoctorError(f"no telemetry from {self.port} for {self.s.telemetry_timeout_s:g} s "
                              "(telemetry_divider 0 in the stored parameters?)") from None
        self._loop.append(t.loop_cycles)
        self._overruns.append(t.overruns)
        return t

    def _fresh(self) -> pm.Telemetry:
        """The first frame sent after now (the subscription queue also holds older ones)."""
        while True:
            try:
                self._frames.get_nowait()
            except queue.Empty:
                break
        return self._next()

    def _window(self, seconds: float) -> list:
        """Frames covering `seconds` of board ticks (at least a few, whatever the telemetry divider)."""
        first = self._fresh()
        frames = [first]
        while frames[-1].tick - first.tick < seconds * self.rate or len(frames) < 10:
            frames.append(self._next())
        return frames

    # ------------------------------------------------------------------ checks
    def run(self) -> Report:
        r = self.report
        h = self.hello
        r.data["firmware"] = {"version": version_text(h.firmware_version), "protocol": h.protocol_version,
                              "control_rate_hz": h.control_rate_hz, "sample_rate_hz": h.sample_rate_hz,
                              "model_id": bytes(h.model_id).hex(), "hidden": h.hidden,
                              "weight_slots": [s.name.lower() if isinstance(s, pm.Slot) else s for s in slot_states(h)]}
        r.row("firmware", f"{version_text(h.firmware_version)}, protocol {h.protocol_version}, "
                          f"{h.control_rate_hz} Hz control, {h.sample_rate_hz} Hz sensors")
        self._check_model()
        self._check_calibration()
        first = self._fresh()
        if self.clear_fault and (first.mode == pm.Mode.FAULT or first.faults):
            r.notes.append(f"cleared the board's faults ({fault_names(first.faults)}) first, as asked")
            self.link.request(pm.ClearFault())
            first = self._fresh()  # after the clear: what still holds latches again within the rest window
        first = self._settled(first)
        mode = _name(pm.Mode, first.mode)
        servo = _name(pm.Servo, first.servo)
        r.data["mode"], r.data["servo"] = mode, servo
        home = np.asarray(first.command_nm, float) / 1e6
        rest = self._window(self.s.rest_s)
        live, railed = self._check_rest(rest)
        self._check_faults(rest, live)
        if first.servo == pm.Servo.OFF:
            r.problem("servos", "off: no home pose",
                      "the board has no home pose stored, so its servos are off and the servo test did not run: set "
                      f"one (host run idle --port {self.port} --home A,B,C --save, the take-up in mm each "
                      "cable is parked at), then run the doctor again")
        elif first.mode != pm.Mode.IDLE:
            how = ("clear it once its cause is fixed (host doctor --clear-fault)" if first.mode == pm.Mode.FAULT
                   else f"put it in idle first (host run idle --port {self.port})")
            r.problem("servo test", f"skipped: the board is in {mode} mode",
                      f"the board is in {mode} mode, so the servo test did not run: {how}")
        elif railed:
            chans = ", ".join(str(ch + 1) for ch in railed)
            r.problem("servo test", "skipped: a channel is railed",
                      f"the servo test did not run: collect mode would latch a sensor fault on the railed channel "
                      f"{chans}; fix it first")
        else:
            r.row("servos", f"on, home {', '.join(f'{v:.3f}' for v in home)} mm")
            self._check_home_region(home)
            self._servo_test(home, live, rest)
        self._check_loop()
        return r

    def _settled(self, first: pm.Telemetry) -> pm.Telemetry:
        """A frame once the robot stands still: the board's own move home (its ramp) done, and settle time after
        it or after power-on (the robot relaxes for a while after a move)."""
        settle = self.s.boot_settle_s * self.rate
        since = 0  # power-on, unless a ramp is seen ending
        t = first
        # twice what a ramp takes across the whole default travel
        deadline = time.monotonic() + 2.0 * (limits.TRAVEL_MAX_NM - limits.TRAVEL_MIN_NM) / limits.RAMP_SPEED_NM_S
        while t.servo == pm.Servo.RAMP or t.tick < since + settle:
            if t.servo == pm.Servo.RAMP:
                since = t.tick + 1
            if time.monotonic() > deadline:
                raise DoctorError("the board's servos did not reach home within a minute (still ramping)")
            t = self._next()
        return t

    def _check_model(self) -> None:
        r, h = self.report, self.hello
        if h.hidden == 0:
            r.problem("model", "none", "the board has no model: compliant mode is unavailable "
                                       f"(host upload-weights WEIGHTS --port {self.port})")
        else:
            region = board_region(h)
            r.row("model", f"LSTM-{h.hidden} {bytes(h.model_id).hex()[:12]}, "
                           + ("training region bounded" if region else "no training region"))
            if region is None:
                r.notes.append("the model carries no training region: the controller is not kept to where it "
                               "was trained")
        states = slot_states(h)
        text = ", ".join(s.name.lower() if isinstance(s, pm.Slot) else str(s) for s in states)
        bad = slot_report(h)
        if bad:
            r.problem("weight slots", text, bad)
        else:
            r.row("weight slots", text + ("" if pm.Slot.RUNNING in states else " (running the compiled-in model)"))

    def _check_calibration(self) -> None:
        """The gauge calibration and railed thresholds in force, as the handshake reports them."""
        r, h = self.report, self.hello
        gain = np.asarray(h.gauge_gain_q16, float) / 65536.0     # mN per count
        offset = np.asarray(h.gauge_offset_q16, float) / 65536.0  # counts at zero tension
        r.data["calibration"] = {"mN_per_count": gain.tolist(), "zero_counts": offset.tolist(),
                                 "rail_low_counts": list(h.rail_low_counts), "rail_high_counts": list(h.rail_high_counts),
                                 "adc_max": h.adc_max}
        r.row("gauge calibration", ", ".join(f"{1e3 / g:.1f}/N @{o:.0f}" for g, o in zip(gain, offset))
              + f" counts; rails {h.rail_low_counts[0]}..{h.rail_high_counts[0]} of {h.adc_max}")
        if all(g == DEFAULT_GAIN_Q16 for g in h.gauge_gain_q16) and all(o == DEFAULT_OFFSET_Q16
                                                                       for o in h.gauge_offset_q16):
            r.notes.append("the gauges carry the firmware's default calibration (50 counts per N, zero at 200 "
                           f"counts), the simulator's amplifier: calibrate a real robot's (host calibrate gauges "
                           f"--port {self.port})")

    def _check_home_region(self, home_mm: np.ndarray) -> None:
        outside = outside_region(self.hello, home_mm, "the home pose") if self.hello.hidden else None
        text = ", ".join(f"{v:.3f}" for v in home_mm) + " mm"
        self.report.data["home_mm"] = [float(v) for v in home_mm]
        if outside:
            self.report.problem("home pose", text, outside)
        else:
            self.report.row("home pose", text + (" (inside the training region)" if board_region(self.hello) else ""))

    def _check_rest(self, frames: list) -> tuple[list[bool], list[int]]:
        """Per channel at rest: (which channels carry a live signal, usable in the servo test; railed channels)."""
        r, s, h = self.report, self.s, self.hello
        tension = np.array([f.tension_mN for f in frames], float)  # (frames, cables) mN
        gauge = np.array([f.gauge_q2 for f in frames], float) / 4.0  # filtered ADC counts
        live, railed = [], []
        r.data["rest"] = []
        ticks_apart = np.median(np.diff([f.tick for f in frames])) if len(frames) > 1 else 1.0
        spacing = max(1, int(round(NOISE_SPACING_S * self.rate / max(1.0, ticks_apart))))
        for ch in range(self.cables):
            y, g = tension[:, ch], gauge[:, ch]
            counts = float(g.mean())
            # from second differences of readings 20 ms apart (past the gauge filter's 12.8 ms memory, whatever the
            # control rate), robustly (median absolute deviation): blind to the slow settling of the robot and to a
            # stray step, not to a gauge that jitters
            d2 = np.diff(y[::spacing], 2)
            noise = float(1.4826 * np.median(np.abs(d2 - np.median(d2))) / math.sqrt(6.0)) / 1e3
            # a real signal dithers by a count or two before the filter: its filtered reading never stands still
            flat = np.ptp(g) == 0 and np.ptp(y) <= 1.0
            low, high = counts < h.rail_low_counts[ch], counts >= h.rail_high_counts[ch]
            entry = {"channel": ch + 1, "tension_N": float(y.mean()) / 1e3, "counts": counts, "noise_N": noise,
                     "peak_to_peak_counts": float(np.ptp(g)), "constant": bool(flat), "railed_low": bool(low),
                     "railed_high": bool(high), "frames": len(y)}
            r.data["rest"].append(entry)
            result = f"{y.mean() / 1e3:6.2f} N, {counts:7.1f} counts, noise {noise:.3f} N rms"
            check = f"channel {ch + 1} at rest"
            if low or high:
                railed.append(ch)
            ok = False
            if flat:
                r.problem(check, result, f"channel {ch + 1} reads a constant {counts:.0f} counts: dead gauge or wiring")
            elif low:
                r.problem(check, result, f"channel {ch + 1} reads {counts:.0f} counts, below its railed-low threshold "
                                         f"{h.rail_low_counts[ch]}: amplifier unpowered or its zero below 0 V")
            elif high:
                r.problem(check, result, f"channel {ch + 1} reads {counts:.0f} counts, at its railed-high threshold "
                                         f"{h.rail_high_counts[ch]} or above: amplifier saturated, or too much gain")
            elif noise > s.noise_limit_N:
                r.problem(check, result, f"channel {ch + 1} is noisy at rest ({noise:.3f} N rms, limit "
                                         f"{s.noise_limit_N:g} N): shielding, grounding or servo PWM pickup")
                ok = True  # noisy, but it still answers a move
            elif y.mean() / 1e3 < s.slack_N:
                r.problem(check, result, f"channel {ch + 1} reads {y.mean() / 1e3:.2f} N with the servos at home: "
                                         "a slack cable (home take-up too low) or a wrong gauge zero")
                ok = True
            else:
                r.row(check, result)
                ok = True
            live.append(ok)
        return live, railed

    def _check_faults(self, frames: list, live: list[bool]) -> None:
        r = self.report
        faults = 0
        for f in frames:
            faults |= f.faults
        r.data["faults"] = fault_names(faults)
        if faults & pm.Fault.SENSOR and all(live):
            r.problems.append("the board latched a sensor fault (a reading railed for 10 ms) though every channel "
                              "reads now: a loose connection")
        if faults & pm.Fault.OVER_TENSION:
            r.problems.append("the board latched an over-tension fault: a cable went above the safe limit")
        stale = [f.name.lower() for f in (pm.Fault.DEADLINE, pm.Fault.REGION, pm.Fault.SLACK) if faults & f]
        if stale:
            r.notes.append(f"reported since the last clear_fault: {', '.join(stale)} (from an earlier session, "
                           "or see the rest checks)")
        r.row("fault flags", fault_names(faults), "ok" if not faults & (pm.Fault.SENSOR | pm.Fault.OVER_TENSION)
              else "PROBLEM")

    def _check_loop(self) -> None:
        r, s = self.report, self.s
        loop = np.array(self._loop, float)
        cycle_hz = float(self.hello.cycle_hz)  # the board says what loop_cycles counts (hello_reply)
        if not cycle_hz:
            r.row("loop work", "not measured (the board has no cycle counter)")
            return
        tick = cycle_hz / self.rate
        median, worst = float(np.median(loop)), float(loop.max())
        overruns = int(self._overruns[-1]) if self._overruns else 0
        during = overruns - int(self._overruns[0]) if self._overruns else 0
        r.data["loop"] = {"median_cycles": median, "max_cycles": worst, "cycles_per_tick": tick,
                          "median_fraction": median / tick, "overruns": overruns, "overruns_during_check": during}
        unit = "ns" if cycle_hz == 1e9 else f"cycles at {cycle_hz / 1e6:g} MHz"
        result = f"median {median:.0f}, max {worst:.0f} {unit} = {100 * median / tick:.1f} % of a tick"
        if median > s.loop_limit * tick:
            r.problem("loop work", result, f"the control loop uses {100 * median / tick:.0f} % of a "
                                           f"{1e3 / self.rate:g} ms tick: lower the control rate or the model size")
        else:
            r.row("loop work", result)
        if overruns:
            r.problem("overruns", str(overruns), f"{overruns} control ticks started late since boot or the last "
                                                 f"clear_fault ({during} during this check): the loop does not keep "
                                                 "its rate")
        else:
            r.row("overruns", "0")

    # ------------------------------------------------------------------ servos
    def _profile(self, k: int, home_nm: np.ndarray) -> tuple[np.ndarray, int, int]:
        """Setpoints (n, 3) nm for cable k: home, up to +excursion, hold, down to -excursion, hold, back home."""
        s = self.s
        d = s.excursion_mm
        per_mm = self.rate / s.speed_mm_s
        hold = max(4, int(round(s.settle_s * self.rate)))

        def ramp(a, b):
            n = max(2, int(math.ceil(abs(b - a) * per_mm)) + 1)
            return list(np.linspace(a, b, n)[1:])

        offs = [0.0] * 3 + ramp(0.0, d) + [d] * hold + ramp(d, -d) + [-d] * hold + ramp(-d, 0.0) + [0.0] * hold
        rows = np.tile(home_nm, (len(offs), 1))
        rows[:, k] += np.round(np.array(offs) * 1e6).astype(np.int64)
        return rows, int(home_nm[k] + round(d * 1e6)), int(home_nm[k] - round(d * 1e6))

    def _stream(self, rows: np.ndarray, rest_mN: np.ndarray, live: list[bool], k: int) -> list:
        """Send the setpoints and return the collect-mode telemetry up to the one of the last; stops for safety."""
        frames: list = []
        sent = 0
        n = len(rows)
        while True:
            while sent < n and (sent - len(frames)) < AHEAD:
                batch = rows[sent:sent + setpoint_ticks_per_frame(rows.shape[1])].astype("<i4")
                self.link.send(pm.Setpoints(first_tick=0, q_nm=batch.tobytes()))
                sent += len(batch)
            t = self._next()
            if t.mode == pm.Mode.FAULT:
                raise _Abort(f"the board latched a fault ({fault_names(t.faults)}) while servo {k + 1} moved")
            if t.mode == pm.Mode.HOLD:
                raise _Abort(f"the board held while servo {k + 1} moved: it missed setpoints (the link is too slow "
                             "or the deadline too short)")
            if t.mode != pm.Mode.COLLECT:
                continue  # frames from before the switch to collect
            frames.append(t)
            rise = (np.asarray(t.tension_mN, float) - rest_mN) / 1e3
            for ch in range(self.cables):
                if live[ch] and rise[ch] > self.s.max_rise_N:
                    raise _Abort(f"channel {ch + 1} rose {rise[ch]:.1f} N while servo {k + 1} moved "
                                 f"{self.s.excursion_mm:g} mm: stopped (a tight or jammed cable, or the wrong servo)")
            if sent >= n and t.queued == 0:
                return frames

    def _servo_test(self, home_mm: np.ndarray, live: list[bool], rest: list) -> None:
        r = self.report
        home_nm = np.round(home_mm * 1e6).astype(np.int64)
        rest_mN = np.array([f.tension_mN for f in rest], float).mean(0)
        r.data["servos"] = []
        set_mode(self.link, "collect")
        try:
            for k in range(self.cables):
                rows, up, down = self._profile(k, home_nm)
                try:
                    frames = self._stream(rows, rest_mN, live, k)
                except _Abort as stop:
                    set_mode(self.link, "idle")  # now: the firmware's ramp takes the cable home
                    r.problem(f"servo {k + 1}", "stopped", str(stop))
                    return
                self._judge(k, frames, up, down)
        finally:
            try:
                set_mode(self.link, "idle")
            except LinkError:
                pass

    def _judge(self, k: int, frames: list, up_nm: int, down_nm: int) -> None:
        r, s = self.report, self.s
        cmd = np.array([f.command_nm[k] for f in frames])
        tension = np.array([f.tension_mN for f in frames], float) / 1e3

        def settled(target):  # the second half of the hold at one end
            idx = np.flatnonzero(cmd == target)
            return tension[idx[len(idx) // 2:]].mean(0) if len(idx) >= 2 else np.full(self.cables, np.nan)

        delta = settled(up_nm) - settled(down_nm)  # take-up minus let-out, per channel
        check = f"servo {k + 1} (+-{s.excursion_mm:g} mm)"
        result = ", ".join(f"ch{ch + 1} {delta[ch]:+.2f} N" for ch in range(self.cables))
        r.data["servos"].append({"servo": k + 1, "delta_N": [float(v) for v in delta], "frames": len(frames)})
        if not np.all(np.isfinite(delta)):
            r.problem(check, "no data", f"servo {k + 1}'s test saw no settled telemetry at home +-{s.excursion_mm:g} mm "
                                        "(a travel limit there, or a telemetry divider too large to judge)")
            return
        mag = np.abs(delta)
        j = int(np.argmax(mag))
        answering = [ch for ch in range(self.cables) if mag[ch] >= s.min_response_N and mag[ch] >= 0.5 * mag[j]]
        lines = []
        if not answering:
            lines.append(f"servo {k + 1} moves no gauge (at most {mag[j]:.2f} N, on channel {j + 1}): servo {k + 1} "
                         f"unpowered or unplugged, or cable {k + 1}'s gauge dead")
        elif len(answering) > 1:
            chans = " and ".join(str(ch + 1) for ch in answering)
            lines.append(f"servo {k + 1} moves the gauges on channels {chans} alike: gauge signals shorted together, "
                         "or cables crossed")
        else:
            if j != k:
                lines.append(f"cable {k + 1}'s gauge answers on channel {j + 1}: channels swapped (gauge connectors, "
                             f"or the signal wires of servos {k + 1} and {j + 1})")
            if delta[j] < 0:
                lines.append(f"servo {k + 1} moves the wrong way: reversed servo or horn (taking up cable {k + 1} "
                             f"lowered its tension by {-delta[j]:.2f} N)")
        if lines:
            r.rows.append((check, result, "PROBLEM"))
            r.problems.extend(lines)
        else:
            r.row(check, result)


def print_report(report: Report, port: str) -> None:
    print(f"host doctor on {port}")
    width = max((len(c) for c, _, _ in report.rows), default=10)
    result_width = max((len(r) for _, r, _ in report.rows), default=10)
    for check, result, verdict in report.rows:
        print(f"  {check:<{width}}  {result:<{result_width}}  {verdict}")
    for note in report.notes:
        print(f"note: {note}")
    for line in report.problems:
        print(f"problem: {line}")
    print(f"{len(report.problems)} problem(s)" if report.problems else "no problems found")


def timed_run(link: Link, settings: DoctorSettings | None = None, clear_fault: bool = False,
              port: str | None = None) -> Report:
    """Run every check; the report carries the wall time it took."""
    started = time.monotonic()
    report = Doctor(link, settings, clear_fault, port).run()
    report.data["seconds"] = round(time.monotonic() - started, 2)
    return report
