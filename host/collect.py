"""Training-data collection (paper Sec. V-C): explore a safe-tension surface, then drive motion styles over it and record."""

from __future__ import annotations

import datetime as _dt
import math
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

import host
from host import motion as M
from host.plant import Plant, PlantSamples
from host.recording import CABLE_FIELDS, FORMAT, RecordingError, RecordingWriter, open_recording, prepare_directory, seal_journal
from host.surface import BandError, TensionBand, TensionSurface, xyc_to_cables

SEGMENT_SECONDS = 20.0  # paper: new motion parameters every 20 s
CHUNK_SECONDS = 0.25  # commands are sent and tensions checked in blocks of this much robot time
EXPLORE_SPEED = 5.0  # mm/s in (x, y, c) while exploring
EXPLORE_SETTLE = 0.5  # s to hold before reading tensions
STOP_IF_OUTSIDE = 0.5  # stop (loudly) if more than this fraction of the last 10 s was outside the band
SLOPE_GUESS = 1.2  # N of least-loaded tension per mm of c: first guess, refined by the explorer's secant steps


class CollectionError(Exception):
    """Collection cannot continue; the recording written so far is kept."""


def software_version() -> str:
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=5,
                                cwd=Path(__file__).resolve().parent).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = ""
    return host.__version__ + (f"+{commit}" if commit else "")


# --------------------------------------------------------------------------- exploration
@dataclass
class Explorer:
    """Moves the robot over rings in (x, y), adjusting c at each pose until the least-loaded cable sits at the
    band's target; records (x, y, c, inside-band). Model-less: it only reads measured tensions."""

    plant: Plant
    band: TensionBand
    step_mm: float = 1.5
    max_rings: int = 12
    tolerance: float = 0.75  # N

    def __post_init__(self):
        self.home = np.asarray(self.plant.home_cables(), float)
        self.pose = np.zeros(3)  # current commanded (x, y, c)
        self.slope = SLOPE_GUESS

    def _go(self, xyc: np.ndarray) -> PlantSamples:
        distance = float(np.max(np.abs(xyc - self.pose)))
        ramp = max(1, int(math.ceil(distance / EXPLORE_SPEED * self.plant.rate_hz)))
        path = self.pose + (xyc - self.pose) * (np.arange(1, ramp + 1) / ramp)[:, None]
        settle = np.tile(xyc, (int(EXPLORE_SETTLE * self.plant.rate_hz), 1))
        self.pose = np.asarray(xyc, float)
        return self.plant.step(self.home + xyc_to_cables(np.vstack([path, settle])))

    def probe(self, x: float, y: float, c: float) -> tuple[float, bool]:
        c_prev = t_prev = None
        for _ in range(8):
            s = self._go(np.array([x, y, c]))
            tension = s.tension[-max(1, int(0.1 * self.plant.rate_hz)):].mean(axis=0)
            low, high = float(tension.min()), float(tension.max())
            error = low - self.band.target_min
            if t_prev is not None and abs(c - c_prev) > 1e-6:
                secant = (low - t_prev) / (c - c_prev)
                if 0.2 < secant < 10.0:
                    self.slope = secant
            if abs(error) < self.tolerance:
                return c, high <= self.band.high - self.band.margin
            c_prev, t_prev = c, low
            c = c - error / self.slope
            if high > self.band.high and error < 0:  # cannot raise the slack side without overloading another
                return c, False
        return c, False

    def run(self, progress: Callable[[float], None] | None = None) -> TensionSurface:
        points = []
        c0, ok0 = self.probe(0.0, 0.0, 0.0)
        if not ok0:
            raise BandError(f"tension band [{self.band.low:g}, {self.band.high:g}] N cannot be held even with the "
                            "robot straight")
        points.append([0.0, 0.0, c0, 1.0])
        known = {0: c0}
        for ring in range(1, self.max_rings + 1):
            radius = ring * self.step_mm
            count = 6 * ring
            ring_ok = 0
            offset = np.pi / count * (ring % 2)
            for k in range(count):
                angle = offset + 2 * np.pi * k / count
                x, y = radius * math.cos(angle), radius * math.sin(angle)
                guess = known.get(ring - 1, c0)
                c, ok = self.probe(x, y, guess)
                points.append([x, y, c, 1.0 if ok else 0.0])
                if ok:
                    ring_ok += 1
                    known[ring] = c
                if progress:
                    progress(self.plant.time)
            if ring_ok < count / 2:  # the band's edge: most of this ring is outside it
                break
        self._go(np.array([0.0, 0.0, c0]))
        return TensionSurface.fit(np.array(points))


# --------------------------------------------------------------------------- collection
@dataclass
class CollectStats:
    ticks: int = 0
    outside_ticks: int = 0
    events: int = 0
    worst_over: float = 0.0
    worst_under: float = 0.0


class Collector:
    """Drives random targets and motion styles over the surface, with back-off, and writes a recording."""

    def __init__(self, plant: Plant, surface: TensionSurface, band: TensionBand, writer: RecordingWriter,
                 rng: np.random.Generator, run: int, t0: float, segment0: int):
        self.plant, self.surface, self.band, self.writer = plant, surface, band, writer
        self.rng, self.run_index, self.t0, self.segment = rng, run, t0, segment0
        self.home = np.asarray(plant.home_cables(), float)
        self.state = M.initial_state()
        self.dc = 0.0  # back-off correction of c, mm
        self.stats = CollectStats()
        self.recent_outside: list[float] = []
        self.travel = None
        robot = plant.describe().get("robot_config")
        if robot:
            self.travel = float(robot["servo"]["travel"]["value"])
        self.chunk = max(1, int(round(CHUNK_SECONDS * plant.rate_hz)))
        self._last_event_t = -math.inf

    def _back_off(self, tension: np.ndarray, t_end: float) -> None:
        over = tension.max() - (self.band.high - self.band.margin)
        under = (self.band.low + self.band.margin) - tension.min()
        correction = 0.0
        if over > 0:
            correction -= over
        if under > 0:
            correction += under
        self.dc = 0.98 * self.dc + 0.3 * correction / SLOPE_GUESS  # decays over ~10 s of chunks
        self.dc = float(np.clip(self.dc, -6.0, 6.0))
        outside = (tension > self.band.high) | (tension < self.band.low)
        if outside.any():
            worst_hi = float(tension.max() - self.band.high)
            worst_lo = float(self.band.low - tension.min())
            self.stats.worst_over = max(self.stats.worst_over, worst_hi)
            self.stats.worst_under = max(self.stats.worst_under, worst_lo)
            M.retreat(self.state)
            if t_end - self._last_event_t >= 1.0:  # one log line per robot second at most
                self.writer.log_event({"t": t_end, "run": self.run_index, "kind": "band_violation",
                                       "max_tension": float(tension.max()), "min_tension": float(tension.min()),
                                       "action": "back off: lower c" if worst_hi > 0 else "back off: raise c"})
                self._last_event_t = t_end
                self.stats.events += 1

    def _segment(self, ticks: int, progress: Callable[[float], None] | None) -> None:
        style = M.draw_style(self.rng, self.surface.region_radius)
        t_start = self.t0 + self.plant.time
        self.writer.log_segment({"segment": self.segment, "run": self.run_index, "t_start": t_start,
                                 **style.as_dict()})
        dt = 1.0 / self.plant.rate_hz
        done = 0
        xy = np.empty((self.chunk, 2))
        sleeping = np.empty(self.chunk, dtype=np.bool_)
        while done < ticks:
            n = min(self.chunk, ticks - done)
            uniforms = self.rng.random((n, 4))
            M.advance(self.state, style.velocity, style.jerkiness, style.sleepiness, dt, uniforms,
                      self.surface.radius_bins, xy[:n], sleeping[:n])
            c = self.surface.c_at(xy[:n]) + self.dc
            xyc = np.column_stack([xy[:n], c])
            cmd = self.home + xyc_to_cables(xyc)
            if self.travel is not None:
                cmd = np.clip(cmd, 0.0, self.travel)
            s = self.plant.step(cmd)
            for event in getattr(self.plant, "take_events", list)():  # a plant that lost and regained its link
                self.writer.log_event({"run": self.run_index, **event, "t_lost": self.t0 + event["t_lost"],
                                       "t_resumed": self.t0 + event["t_resumed"], "t": self.t0 + event["t_resumed"]})
                self.stats.events += 1
            outside = np.any((s.tension > self.band.high) | (s.tension < self.band.low), axis=1)
            self._record(s, xyc, sleeping[:n], outside)
            self._back_off(s.tension, self.t0 + s.time[-1])
            self._watchdog(outside)
            done += n
            if progress:
                progress(n / self.plant.rate_hz)
        self.segment += 1

    def _record(self, s: PlantSamples, xyc: np.ndarray, sleeping: np.ndarray, outside: np.ndarray) -> None:
        n = len(s)
        cols = {"t": self.t0 + s.time, "run": np.full(n, self.run_index, np.int16),
                "segment": np.full(n, self.segment, np.int32), "sleeping": sleeping.copy(),
                "x": xyc[:, 0], "y": xyc[:, 1], "c": xyc[:, 2], "band_violation": outside}
        for name in CABLE_FIELDS:
            values = getattr(s, name)
            for i in range(3):
                cols[f"{name}_{i + 1}"] = values[:, i]
        self.writer.append(cols)
        self.stats.ticks += n
        self.stats.outside_ticks += int(outside.sum())

    def _watchdog(self, outside: np.ndarray) -> None:
        self.recent_outside.append(float(outside.mean()))
        window = max(1, int(10.0 / CHUNK_SECONDS))
        if len(self.recent_outside) > window:
            self.recent_outside.pop(0)
        if len(self.recent_outside) == window and np.mean(self.recent_outside) > STOP_IF_OUTSIDE:
            raise CollectionError(
                f"tensions stayed outside the band [{self.band.low:g}, {self.band.high:g}] N for most of the last "
                f"10 s despite backing off (worst: {self.stats.worst_over:+.1f} N over, "
                f"{self.stats.worst_under:+.1f} N under); stopped, the recording so far is kept")

    def run(self, seconds: float, progress: Callable[[float], None] | None = None) -> CollectStats:
        per_segment = int(round(SEGMENT_SECONDS * self.plant.rate_hz))
        total = int(round(seconds * self.plant.rate_hz))
        done = 0
        while done < total:
            n = min(per_segment, total - done)
            self._segment(n, progress)
            done += n
        return self.stats


# --------------------------------------------------------------------------- the whole job
@dataclass
class CollectResult:
    root: Path
    seconds: float
    rows: int
    stats: CollectStats
    wall_seconds: float
    explored_points: int


def collect(out: Path, plant_factory: Callable[[int, int], Plant], seconds: float, band: TensionBand, seed: int = 0,
            resume: bool = False, overwrite: bool = False, progress: bool = True,
            part_seconds: float = 600.0, explore_step: float = 1.5) -> CollectResult:
    """Record `seconds` of robot data in total into `out` (continuing it with resume).

    plant_factory(seed, run) gives the robot for one run; runs are the continuous stretches of a recording.
    """
    from tqdm import tqdm

    out = Path(out)
    start_wall = time.perf_counter()
    prepare_directory(out, resume=resume, overwrite=overwrite)
    if resume:
        seal_journal(out)
        rec = open_recording(out)
        meta = rec.meta
        stored_band = TensionBand(*meta["band"])
        if stored_band != band:
            raise RecordingError(f"the recording was made with band [{stored_band.low:g}, {stored_band.high:g}] N; "
                                 "resume it with the same band")
        seed = int(meta["seed"])
        t = rec.columns("t")["t"]
        already = float(t[-1]) if len(t) else 0.0
        run = len(meta["runs"])
        segment0 = (max(s["segment"] for s in rec.segments) + 1) if rec.segments else 0
        surface = TensionSurface.from_dict(meta["surface"])
    else:
        already, run, segment0 = 0.0, 0, 0
    plant = plant_factory(seed, run)
    writer = RecordingWriter(out, plant.rate_hz, part_seconds=part_seconds)
    rng = np.random.default_rng([seed, run])
    remaining = max(0.0, seconds - already)
    bar = tqdm(total=round(seconds, 2), initial=round(already, 2), unit="s", unit_scale=False, disable=not progress,
               desc="robot time", dynamic_ncols=True, bar_format="{desc}: {n:.0f}/{total:.0f} s |{bar}| {rate_fmt} ETA {remaining}")
    explored = 0
    try:
        if not resume:
            info = plant.describe()
            if "robot_config" in info:
                band.validate(float(info["robot_config"]["servo"]["max_safe_force"]["value"]))
            surface = Explorer(plant, band, step_mm=explore_step).run()
            explored = len(surface.points)
            meta = {"format": FORMAT, "software_version": software_version(),
                    "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                    "seed": seed, "rate_hz": plant.rate_hz, "band": [band.low, band.high],
                    "segment_seconds": SEGMENT_SECONDS, "plant": info, "surface": surface.to_dict(),
                    "explore_seconds": plant.time, "columns": "see host.recording.SCHEMA", "runs": []}
            # the recording's clock starts after exploration
            t0 = -plant.time
        else:
            t0 = already - plant.time
        meta["runs"].append({"run": run, "t_start": t0 + plant.time, "started": _dt.datetime.now(_dt.timezone.utc)
                             .isoformat(timespec="seconds"), "plant_seed": plant.describe().get("seed")})
        writer.write_meta(meta)
        if resume:
            writer.log_event({"t": already, "run": run, "kind": "resume"})
        collector = Collector(plant, surface, band, writer, rng, run, t0, segment0)
        stats = collector.run(remaining, progress=bar.update)
    finally:
        writer.close()
        bar.close()
        plant.close()
    rec = open_recording(out)
    rows = rec.table().num_rows
    return CollectResult(out, rows / plant.rate_hz, rows, stats, time.perf_counter() - start_wall, explored)
