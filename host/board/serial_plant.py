"""A Plant behind the firmware's serial protocol: collect mode, setpoints out, telemetry back (board, SITL or QEMU).

`step` streams the commands as setpoints (a few ticks ahead of the firmware, never more than its queue holds) and
returns the telemetry of exactly those ticks. Ground truth is unknown (NaN), as on a real robot.

When the link drops (the port fails, or telemetry stops) the plant reopens the port and puts the firmware back
in collect mode, for up to `reconnect_s`; the ticks whose telemetry was lost are sent again after the gap, whose
length in robot time is the outage's wall time, so rows are neither repeated nor lost beyond it. Each gap is
kept in `take_events()` for the recording's event log.
"""

from __future__ import annotations

import queue
import time

import numpy as np
import serial

from host.protocol import messages as pm
from host.protocol.commands import (DEFAULT_SPEED_MM_S, DEFAULT_TRAVEL_MM, MAX_TENSION_N, board_home, params_message,
                                    request, set_mode, setpoint_ticks_per_frame, telemetry_divider_for,
                                    telemetry_frame_bytes, wait_at_home)
from host.board.gauges import board_calibration
from host.protocol.link import Link, LinkError, slot_states
from host.plant import Plant, PlantLimits, PlantSamples

AHEAD = 60  # ticks queued ahead of the firmware (its queue holds 128)


class LinkLost(LinkError):
    """Telemetry stopped or the port failed: worth reconnecting (unlike a fault or a hold)."""


class SerialPlant(Plant):
    def __init__(self, port: str, home_mm=None, sitl=None, reconnect_s: float = 30.0, baudrate: int = pm.LINK_BAUD,
                 q_range_mm=DEFAULT_TRAVEL_MM, max_speed_mm_s: float = DEFAULT_SPEED_MM_S,
                 max_safe_tension_N: float = MAX_TENSION_N):
        """sitl: the software-in-the-loop firmware behind `port`, if this plant started it (closed with it);
        baudrate: the line rate set on a serial device. home_mm (per cable), q_range_mm (travel) and max_speed_mm_s
        go to the board's parameters (not stored); without home_mm the board's own: the pose it holds in idle; one
        value: that take-up for every cable.
        max_safe_tension_N: the robot's, for the collector's band check (the board does not know it)."""
        self.sitl = sitl
        self.port_name = port
        self.baudrate = baudrate
        self.reconnect_s = reconnect_s
        self._home = None if home_mm is None else np.asarray(home_mm, float)
        self.q_range_mm, self.max_speed_mm_s = tuple(q_range_mm), float(max_speed_mm_s)
        self._limits = PlantLimits(self.q_range_mm, float(max_safe_tension_N))
        self.link = self._connect()
        self.rate_hz = float(self.hello.control_rate_hz)
        self._ticks = 0
        self._events: list[dict] = []
        self._last_rx = time.monotonic()

    def _connect(self, resume: bool = False) -> Link:
        """resume: after a dropped link, where the board holds the collection's pose (kept: the plan goes on from
        there); else the board first goes idle, so it ramps to the home the collection starts from."""
        link = Link(self.port_name, baudrate=self.baudrate)
        try:
            self.hello = link.handshake()
            cables, rate = int(self.hello.cables), float(self.hello.control_rate_hz)
            if self._home is not None and self._home.size == 1:  # one take-up for every cable
                self._home = np.full(cables, float(self._home.reshape(-1)[0]))
            if self._home is not None and self._home.size != cables:
                raise LinkError(f"the home gives {self._home.size} take-ups; the board on {self.port_name} drives "
                                f"{cables} cables: give one per cable, or one for all")
            if self.sitl is None and telemetry_divider_for(rate, cables, self.baudrate) > 1:
                raise LinkError(f"collecting needs every tick's telemetry, {telemetry_frame_bytes(cables)} bytes for "
                                f"{cables} cables, which {self.baudrate} baud cannot carry at {rate:g} Hz: run the "
                                "board at a lower control rate")
            if not resume and self.hello.mode != pm.Mode.IDLE:
                set_mode(link, "idle")
            if self._home is None:  # the simulator's home is no real robot's: the board's own, or ask for one
                if self.hello.servo != pm.Servo.OFF:
                    wait_at_home(link, None, self.max_speed_mm_s)  # idle's ramp there, if it was elsewhere
                self._home = board_home(link)
                if self._home is None:
                    raise LinkError("the board shows no home pose (it has none stored, or is not idle at home): "
                                    "give --home A,B,C, the take-up in mm each cable is parked at")
            request(link, params_message(rate, self._home, deadline_s=0.5, telemetry_divider=1,
                                         q_range_mm=self.q_range_mm, max_speed_mm_s=self.max_speed_mm_s),
                    "collecting")
            # idle ramps to a new home slowly: collect from there, not from half-way (its first setpoint is home)
            if not resume:
                wait_at_home(link, self._home, self.max_speed_mm_s)
            set_mode(link, "collect")
        except LinkError:
            link.close()
            raise
        self._telemetry = link.subscribe()
        return link

    def _reconnect(self, cause: Exception) -> None:
        self.link.close()
        deadline = time.monotonic() + self.reconnect_s
        while True:
            try:
                self.link = self._connect(resume=True)
                return
            except LinkError as exc:
                if time.monotonic() > deadline:
                    raise LinkError(f"the link to {self.port_name} dropped ({cause}) and did not come back within "
                                    f"{self.reconnect_s:g} s: {exc}") from None
                time.sleep(0.2)

    def take_events(self) -> list[dict]:
        """Gaps since the last call: {"kind": "link_gap", "t_lost", "t_resumed", "cause"} in plant time."""
        out, self._events = self._events, []
        return out

    @property
    def time(self) -> float:
        return self._ticks / self.rate_hz

    def home_cables(self) -> np.ndarray:
        return self._home.copy()

    @property
    def limits(self) -> PlantLimits:
        return self._limits

    def describe(self) -> dict:
        out = {"plant": "serial", "port": self.link.name, "rate_hz": self.rate_hz,
               "firmware_version": self.hello.firmware_version, "model_id": bytes(self.hello.model_id).hex(),
               "weight_slots": [s.name.lower() if isinstance(s, pm.Slot) else s for s in slot_states(self.hello)],
               # the board's own, from the handshake (after a reconnect, the newest): what its tensions came from
               "calibration": board_calibration(self.hello).describe()}
        if self.sitl is not None:  # the recording's metadata names the simulated robot behind the firmware
            out["sitl"] = self.sitl.robot.describe()
        return out

    def step(self, cables, stage=None, tip_force=None) -> PlantSamples:
        if tip_force is not None and np.any(np.asarray(tip_force) != 0):
            raise LinkError("a real robot cannot be given a tip force; that is the simulator's")
        cables = np.atleast_2d(np.asarray(cables, float))
        n = len(cables)
        q_nm = np.round(cables * 1e6).astype("<i4")
        rows: list[pm.Telemetry] = []
        tick_of_row: list[int] = []  # plant tick of each row: consecutive, except across a gap
        next_tick = self._ticks
        while len(rows) < n:
            try:
                self._stream(q_nm, rows, tick_of_row, next_tick)
            except (LinkLost, serial.SerialException, OSError, TypeError, AttributeError) as exc:
                lost_at = self._last_rx  # the outage began with the last telemetry that arrived
                t_lost = (tick_of_row[-1] + 1 if tick_of_row else next_tick) / self.rate_hz
                self._reconnect(exc)
                gap = max(1, int(round((time.monotonic() - lost_at) * self.rate_hz)))
                next_tick = (tick_of_row[-1] + 1 if tick_of_row else next_tick) + gap
                self._events.append({"kind": "link_gap", "t_lost": t_lost, "t_resumed": next_tick / self.rate_hz,
                                     "cause": str(exc) or type(exc).__name__})
        self._ticks = tick_of_row[-1] + 1
        tension = np.array([t.tension_mN for t in rows]) / 1e3
        return PlantSamples(
            time=(np.array(tick_of_row) + 1) / self.rate_hz, command=cables.copy(), tension=tension,
            adc=np.array([t.gauge_q2 for t in rows]) / 4.0, stage=np.zeros(n),  # the board's filtered raw reading
            **PlantSamples.unknown_ground_truth(n, cables=tension.shape[1]))

    def _stream(self, q_nm: np.ndarray, rows: list, tick_of_row: list, first_tick: int) -> None:
        """Send the commands from len(rows) on and collect their telemetry; raises LinkLost when it stops."""
        n = len(q_nm)
        start = len(rows)
        sent = start
        deadline = time.monotonic() + 10.0 + 2.0 * (n - start) / self.rate_hz
        while len(rows) < n:
            while sent < n and sent - len(rows) < AHEAD:
                k = min(setpoint_ticks_per_frame(q_nm.shape[1]), n - sent)
                self.link.send(pm.Setpoints(first_tick=first_tick + sent - start, q_nm=q_nm[sent:sent + k].tobytes()))
                sent += k
            try:
                t = self._telemetry.get(timeout=max(0.1, deadline - time.monotonic()))
            except queue.Empty:
                raise LinkLost(f"telemetry stopped on {self.link.name}") from None
            self._last_rx = time.monotonic()
            if t.mode == pm.Mode.COLLECT:
                rows.append(t)
                tick_of_row.append(first_tick + len(rows) - 1 - start)
            elif t.mode == pm.Mode.FAULT:
                raise LinkError(f"the firmware latched a fault (flags {pm.Fault(t.faults)!r})")
            elif t.mode == pm.Mode.HOLD and len(rows) > start:
                raise LinkError(f"the firmware holds (flags {pm.Fault(t.faults)!r}): it missed setpoints")

    def close(self) -> None:
        # idle, not hold: the board then ramps home and takes what comes next (an upload, a parameter save), which
        # it refuses in hold
        try:
            set_mode(self.link, "idle")
        except LinkError:
            pass
        self.link.close()
        if self.sitl is not None:
            self.sitl.close()


def open_port(port: str, seed: int = 0, rate_hz: int = 100, config=None, scenario=None, calibrate: bool = True):
    """(link port name, Sitl or None): the word 'sitl' starts the software-in-the-loop firmware for this command
    (scenario: what happens to its robot, e.g. host.firmware.sitl.GaugeRig for a calibration; calibrate: see
    Sitl, False for a new board's gauges)."""
    if port != "sitl":
        return port, None
    from host.firmware.sitl import Sitl

    sitl = Sitl(rate_hz=rate_hz, seed=seed, config=config, scenario=scenario, calibrate=calibrate)
    return sitl.port, sitl


def serial_plant_factory(port: str, config=None, baudrate: int = pm.LINK_BAUD, home_mm=None,
                         q_range_mm=DEFAULT_TRAVEL_MM, max_speed_mm_s: float = DEFAULT_SPEED_MM_S):
    """plant_factory(seed, run) for `host collect --port`: the same robot for every run. home_mm: per cable (default:
    SITL's simulated robot's, or the board's own)."""
    from host.sim import load_config

    safe = float((config or load_config()).as_document()["servo"]["max_safe_force"]["value"])

    def factory(seed: int, run: int):
        name, sitl = open_port(port, seed=seed, config=config)
        home = home_mm if home_mm is not None else sitl.robot.home_cables() if sitl else None
        try:
            return SerialPlant(name, home_mm=home, sitl=sitl, baudrate=baudrate, q_range_mm=q_range_mm,
                               max_speed_mm_s=max_speed_mm_s, max_safe_tension_N=safe)
        except LinkError:
            if sitl:
                sitl.close()
            raise

    return factory
