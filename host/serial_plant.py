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

from host import protocol_messages as pm
from host.commands import params_message, set_mode
from host.link import Link, LinkError, slot_states
from host.plant import Plant, PlantSamples

BATCH = 20  # setpoints per frame (the schema's maximum)
AHEAD = 60  # ticks queued ahead of the firmware (its queue holds 128)


class LinkLost(LinkError):
    """Telemetry stopped or the port failed: worth reconnecting (unlike a fault or a hold)."""


class SerialPlant(Plant):
    def __init__(self, port: str, home_mm=None, counts_per_N: float = 50.0, zero_counts: float = 200.0,
                 sitl=None, reconnect_s: float = 30.0):
        """sitl: the software-in-the-loop firmware behind `port`, if this plant started it (closed with it)."""
        self.sitl = sitl
        self.port_name = port
        self.reconnect_s = reconnect_s
        self._home = np.asarray(home_mm if home_mm is not None else np.full(3, 14.5), float)
        self.link = self._connect()
        self.rate_hz = float(self.hello.control_rate_hz)
        self.counts_per_N, self.zero_counts = counts_per_N, zero_counts
        self._ticks = 0
        self._events: list[dict] = []
        self._last_rx = time.monotonic()

    def _connect(self) -> Link:
        link = Link(self.port_name)
        try:
            self.hello = link.handshake()
            link.request(params_message(float(self.hello.control_rate_hz), self._home, deadline_s=0.5))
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
                self.link = self._connect()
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

    def describe(self) -> dict:
        out = {"plant": "serial", "port": self.link.name, "rate_hz": self.rate_hz,
               "firmware_version": self.hello.firmware_version, "model_id": bytes(self.hello.model_id).hex(),
               "weight_slots": [s.name.lower() if isinstance(s, pm.Slot) else s for s in slot_states(self.hello)],
               "calibration": {"counts_per_N": self.counts_per_N, "zero_counts": self.zero_counts}}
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
            adc=tension * self.counts_per_N + self.zero_counts, stage=np.zeros(n),
            **PlantSamples.unknown_ground_truth(n))

    def _stream(self, q_nm: np.ndarray, rows: list, tick_of_row: list, first_tick: int) -> None:
        """Send the commands from len(rows) on and collect their telemetry; raises LinkLost when it stops."""
        n = len(q_nm)
        start = len(rows)
        sent = start
        deadline = time.monotonic() + 10.0 + 2.0 * (n - start) / self.rate_hz
        while len(rows) < n:
            while sent < n and sent - len(rows) < AHEAD:
                k = min(BATCH, n - sent)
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
        try:
            set_mode(self.link, "hold")
        except LinkError:
            pass
        self.link.close()
        if self.sitl is not None:
            self.sitl.close()


def open_port(port: str, seed: int = 0, rate_hz: int = 100, config=None):
    """(link port name, Sitl or None): the word 'sitl' starts the software-in-the-loop firmware for this command."""
    if port != "sitl":
        return port, None
    from host.sitl import Sitl

    sitl = Sitl(rate_hz=rate_hz, seed=seed, config=config)
    return sitl.port, sitl


def serial_plant_factory(port: str, config=None):
    """plant_factory(seed, run) for `host collect --port`: the same robot for every run."""
    def factory(seed: int, run: int):
        name, sitl = open_port(port, seed=seed, config=config)
        try:
            return SerialPlant(name, home_mm=sitl.robot.home_cables() if sitl else None, sitl=sitl)
        except LinkError:
            if sitl:
                sitl.close()
            raise

    return factory
