"""The plant interface: what every robot (the built-in simulator, another simulator, a real board) offers the rest of host.

A plant runs at a fixed control rate. Each call to `step` sends one cable command per control tick and
returns what the robot reported at the end of each tick. Units at this interface: millimetres for cable
take-up, stage position and tip position; newtons for tensions and forces; seconds for time.

Ground truth (true, internal and external tension, tip position, contact force) is only known to a
simulator; a real robot reports NaN there. External loads and obstacles are inputs a simulator honours
and a real robot rejects, because on a real robot they are physical.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field, fields

import numpy as np


@dataclass
class PlantSamples:
    """Per-tick reports of one `step` call; arrays are (n, 3) per cable unless noted."""

    time: np.ndarray  # (n,) s, end of each tick since reset
    command: np.ndarray  # commanded cable take-up, mm
    tension: np.ndarray  # filtered, calibrated gauge reading, N (what a controller sees)
    adc: np.ndarray  # filtered gauge reading in ADC counts
    cable: np.ndarray  # actual cable take-up at the servo wheel, mm (NaN if unknown)
    tension_true: np.ndarray  # noise-free tension at the gauge, N (NaN if unknown)
    tension_internal: np.ndarray  # what the same command history gives without external loads, N
    tension_external: np.ndarray  # tension_true - tension_internal, N
    tip: np.ndarray  # tip position in the world frame, mm (NaN if unknown)
    contact_force: np.ndarray  # (n,) total normal force from obstacles, N
    stage: np.ndarray  # (n,) insertion stage position, mm

    def __len__(self) -> int:
        return len(self.time)

    @staticmethod
    def concatenate(parts: list["PlantSamples"]) -> "PlantSamples":
        return PlantSamples(**{f.name: np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(PlantSamples)})

    @staticmethod
    def unknown_ground_truth(n: int) -> dict[str, np.ndarray]:
        """Fields a real robot cannot measure, filled with NaN."""
        nan3 = np.full((n, 3), np.nan)
        return dict(cable=nan3, tension_true=nan3.copy(), tension_internal=nan3.copy(),
                    tension_external=nan3.copy(), tip=nan3.copy(), contact_force=np.full(n, np.nan))


@dataclass(frozen=True)
class Tube:
    """A rigid curved tube fixed in the world: straight lead-in along +z from `entry_z`, then a bend."""

    inner_radius: float  # mm
    bend_radius: float  # mm, of the centreline
    bend_angle: float  # deg
    entry_z: float  # mm, height of the mouth
    straight_length: float  # mm, lead-in before the bend
    bend_direction: float = 0.0  # deg in the xy plane, 0 = toward +x

    @classmethod
    def from_config(cls, cfg) -> "Tube":
        p = {k.split(".", 1)[1]: cfg.params[k] for k in cfg.params if k.startswith("tube.")}
        mm = lambda name: p[name].si * 1000.0  # noqa: E731
        return cls(inner_radius=mm("inner_radius"), bend_radius=mm("bend_radius"),
                   bend_angle=float(np.degrees(p["bend_angle"].si)), entry_z=mm("entry_z"),
                   straight_length=mm("straight_length"), bend_direction=float(np.degrees(p["bend_direction"].si)))


@dataclass(frozen=True)
class Plane:
    """A rigid wall: points with (x - point) . normal < 0 are inside it. Disks touch it with their radius."""

    point: tuple[float, float, float]  # mm
    normal: tuple[float, float, float] = field(default=(0.0, 0.0, 1.0))  # points into free space


Obstacle = Tube | Plane


class Plant(abc.ABC):
    """A 3-tendon robot behind a fixed-rate control loop."""

    #: control ticks per second
    rate_hz: float

    @property
    @abc.abstractmethod
    def time(self) -> float:
        """Seconds of robot time since reset."""

    @abc.abstractmethod
    def step(self, cables, stage=None, tip_force=None) -> PlantSamples:
        """Send commands for n ticks: cables (n, 3) or (3,) mm; stage (n,) mm; tip_force (n, 3) or (3,) N."""

    def set_obstacles(self, obstacles: list[Obstacle]) -> None:
        """Place rigid obstacles in the world (simulators only)."""
        raise NotImplementedError(f"{type(self).__name__} cannot place obstacles: they are physical")

    @abc.abstractmethod
    def home_cables(self) -> np.ndarray:
        """The (3,) cable take-up in mm where the straight robot holds its working pretension."""

    @abc.abstractmethod
    def describe(self) -> dict:
        """Identity, configuration and calibration, for recording metadata."""

    def power_cycle(self, seed: int) -> bool:
        """Restart the robot as at power-on (straight, at rest, at home), if this plant can; returns whether it did.

        A collection calls it so that training sees the starts the firmware sees: a robot just switched on and an
        LSTM at zero state. `time` starts again from zero. A real robot cannot be switched off from here."""
        return False

    def close(self) -> None:
        """Release the connection, if any."""
