"""The plant interface: what every robot (the built-in simulator, another simulator, a real board) offers the rest of host.

A plant runs at a fixed control rate. Each call to `step` sends one cable command per control tick and
returns what the robot reported at the end of each tick. Units at this interface: millimetres for cable
take-up, stage position and tip position; newtons for tensions and forces; seconds for time.

Ground truth (true, internal and external tension, tip position, contact force) is only known to a
simulator; a real robot reports NaN there. External loads and obstacles are inputs a simulator honours
and a real robot rejects, because on a real robot they are physical.

What a plant states about itself:
  * `limits` (PlantLimits): the command travel and the highest safe tension. The collector clips every command
    to the travel and refuses a tension band above the safe tension; it will not collect from a plant without them.
  * `describe()`: a JSON-ready dict kept in each recording's metadata, with
      "plant"        a short name of the kind of plant ("simulator", "serial", "springs", ...);
      "identity"     what robot this is: a model trained on a recording with another identity is refused;
      "calibration"  the gauges' gains and offsets the tensions were computed with;
      "robot_config" the built-in simulator's own configuration; only the built-in simulator has it, and its
                     identity is that configuration (it carries no separate "identity", so that its recordings
                     keep the metadata fingerprints of the committed models);
    and anything else the plant wants recorded (seed, rate_hz, ...). `plant_identity` reads the identity back.
  * the noise floor: `PlantSamples.tension_clean`, the gauge reading with its noise and drift taken out (same
    filter, same calibration), when the plant knows it. The collector keeps |tension - tension_clean| per run
    in the recording, so `host compare` can show what no predictor can beat.
  * for SITL (host/firmware/sitl.py), a plant that implements `AnalogGauges`: the gauges' analogue level in ADC counts at
    the end of each tick, from which SITL makes the raw ADC samples the firmware reads.

`load_plant("module:Class")` or an entry point's name in the group `tendon_compliance.plants` names a plant for
the command line (`--plant`); the class is called as `Class(seed=...)`.
"""

from __future__ import annotations

import abc
import importlib
import inspect
import math
from dataclasses import dataclass, field, fields
from typing import Callable, Protocol, runtime_checkable

import numpy as np

ENTRY_POINT_GROUP = "tendon_compliance.plants"


@dataclass
class PlantSamples:
    """Per-tick reports of one `step` call; arrays are (n, cables) unless noted."""

    time: np.ndarray  # (n,) s, end of each tick since reset
    command: np.ndarray  # commanded cable take-up, mm
    tension: np.ndarray  # filtered, calibrated gauge reading, N (what a controller sees)
    adc: np.ndarray  # filtered gauge reading in ADC counts
    cable: np.ndarray  # actual cable take-up at the servo wheel, mm (NaN if unknown)
    tension_true: np.ndarray  # noise-free tension at the gauge, N (NaN if unknown)
    tension_internal: np.ndarray  # what the same command history gives without external loads, N
    tension_external: np.ndarray  # tension_true - tension_internal, N
    tip: np.ndarray  # (n, 3) tip position in the world frame, mm (NaN if unknown)
    contact_force: np.ndarray  # (n,) total normal force from obstacles, N
    stage: np.ndarray  # (n,) insertion stage position, mm
    # the gauge reading with its noise and drift taken out, N: the same filter and calibration as `tension`, so
    # tension - tension_clean is what no command history can predict (None or NaN: the plant does not know it)
    tension_clean: np.ndarray | None = None
    # the load's own tension in each cable inside the robot, N: distal tension minus the unloaded twin's, before
    # the guides' friction passes it to the gauge (tension_external is what reaches the gauge); None: unknown
    tension_external_distal: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.time)

    def clean(self) -> np.ndarray:
        """tension_clean as an (n, cables) array, NaN where the plant does not know it."""
        return _known(self.tension_clean, self.tension.shape)

    def external_distal(self) -> np.ndarray:
        """tension_external_distal as an (n, cables) array, NaN where the plant does not know it."""
        return _known(self.tension_external_distal, self.tension.shape)

    @staticmethod
    def concatenate(parts: list["PlantSamples"]) -> "PlantSamples":
        optional = ("tension_clean", "tension_external_distal")  # None where a plant does not know them
        out = {f.name: np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(PlantSamples)
               if f.name not in optional}
        for name in optional:
            if any(getattr(p, name) is not None for p in parts):
                out[name] = np.concatenate([_known(getattr(p, name), p.tension.shape) for p in parts])
        return PlantSamples(**out)

    @staticmethod
    def unknown_ground_truth(n: int, *, cables: int) -> dict[str, np.ndarray]:
        """Fields a real robot cannot measure, filled with NaN; per-cable ones sized by its `cables`."""
        per_cable = np.full((n, cables), np.nan)
        return dict(cable=per_cable, tension_true=per_cable.copy(), tension_internal=per_cable.copy(),
                    tension_external=per_cable.copy(), tip=np.full((n, 3), np.nan), contact_force=np.full(n, np.nan))


def _known(values: np.ndarray | None, shape: tuple) -> np.ndarray:
    """An optional per-cable report of `shape` (n, cables), NaN where it is None."""
    return np.full(shape, np.nan) if values is None else values


@dataclass(frozen=True)
class Tube:
    """A rigid curved tube fixed in the world: straight lead-in along +z from `entry_z`, then a bend; with a second
    bend angle, a bend back the other way after it (an S, for a robot of two segments), then a straight exit."""

    inner_radius: float  # mm
    bend_radius: float  # mm, of the centreline
    bend_angle: float  # deg
    entry_z: float  # mm, height of the mouth
    straight_length: float  # mm, lead-in before the bend
    bend_direction: float = 0.0  # deg in the xy plane, 0 = toward +x
    second_bend_angle: float = 0.0  # deg, turning back toward the lead-in's direction; 0: one bend
    second_bend_radius: float | None = None  # mm; None: bend_radius

    @classmethod
    def from_config(cls, cfg) -> "Tube":
        p = {k.split(".", 1)[1]: cfg.params[k] for k in cfg.params if k.startswith("tube.")}
        mm = lambda name: p[name].si * 1000.0  # noqa: E731
        return cls(inner_radius=mm("inner_radius"), bend_radius=mm("bend_radius"),
                   bend_angle=float(np.degrees(p["bend_angle"].si)), entry_z=mm("entry_z"),
                   straight_length=mm("straight_length"), bend_direction=float(np.degrees(p["bend_direction"].si)),
                   second_bend_angle=float(np.degrees(p["second_bend_angle"].si)),
                   second_bend_radius=mm("second_bend_radius") if p["second_bend_radius"].si > 0 else None)

    def end(self) -> tuple[np.ndarray, np.ndarray]:
        """(point mm, unit tangent) where the centreline's bends end and its straight exit begins: a tip past the
        plane through it has gone through the whole tube."""
        e = np.array([math.cos(math.radians(self.bend_direction)), math.sin(math.radians(self.bend_direction)), 0.0])
        z = np.array([0.0, 0.0, 1.0])
        a1 = math.radians(self.bend_angle)
        r1 = self.bend_radius
        # in the bend plane (u along e, w up): the first bend turns from +w toward +u, the second back by its angle
        u, w = r1 * (1.0 - math.cos(a1)), self.entry_z + self.straight_length + r1 * math.sin(a1)
        a2 = math.radians(self.second_bend_angle)
        if a2 > 0:
            r2 = self.bend_radius if self.second_bend_radius is None else self.second_bend_radius
            cu, cw = u - r2 * math.cos(a1), w + r2 * math.sin(a1)  # its centre, on the other side of the path
            u, w = cu + r2 * math.cos(a1 - a2), cw - r2 * math.sin(a1 - a2)
        heading = a1 - a2
        return u * e + w * z, math.sin(heading) * e + math.cos(heading) * z


@dataclass(frozen=True)
class Plane:
    """A rigid wall: points with (x - point) . normal < 0 are inside it. Disks touch it with their radius."""

    point: tuple[float, float, float]  # mm
    normal: tuple[float, float, float] = field(default=(0.0, 0.0, 1.0))  # points into free space


@dataclass(frozen=True)
class Bar:
    """A rigid straight rod, a probe pressed against the robot's side: points within `radius` of its axis are inside
    it. Disks touch it with their radius; unlike a wall it can push on one disk of a straight robot alone."""

    point: tuple[float, float, float]  # mm, on its axis
    axis: tuple[float, float, float] = field(default=(0.0, 1.0, 0.0))
    radius: float = 3.0  # mm


Obstacle = Tube | Plane | Bar


@dataclass(frozen=True)
class PlantLimits:
    """What the robot may be asked to do: the collector clips commands to `travel_mm` and refuses a tension band
    above `max_safe_tension_N`."""

    travel_mm: tuple[float, float]  # lowest and highest cable take-up a command may ask for, mm
    max_safe_tension_N: float  # highest tension any cable may carry, N

    def __post_init__(self):
        lo, hi = (float(v) for v in self.travel_mm)
        if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise ValueError(f"plant travel must be two finite numbers, lowest first, not {self.travel_mm!r}")
        if not (np.isfinite(self.max_safe_tension_N) and self.max_safe_tension_N > 0):
            raise ValueError(f"plant safe tension must be a positive number, not {self.max_safe_tension_N!r}")


@runtime_checkable
class AnalogGauges(Protocol):
    """What SITL needs of a plant besides `Plant`: the gauges' analogue signal, before the board's ADC and filter.

    SITL steps the plant one tick at a time, turns the level at the start and at the end of each tick into raw
    samples (interpolated, with `gauge_noise_counts` rms of white noise, rounded and clamped to `adc_bits`) and
    hands them to the firmware, which filters and calibrates them as on a board."""

    adc_bits: int  # resolution of the board's ADC
    gauge_noise_counts: float  # rms white noise of one raw sample, counts

    def gauge_counts(self, tension_N: np.ndarray) -> np.ndarray:
        """The (3,) analogue level in ADC counts the gauges give now, carrying tensions (3,) N (the plant's
        tension_true, or a load hung on a gauge on a calibration bench)."""


class Plant(abc.ABC):
    """A tendon robot behind a fixed-rate control loop: 3 cables for the paper's robot, or any number (its
    home_cables()' length), grouped by segment (`segments`)."""

    #: control ticks per second
    rate_hz: float

    @property
    @abc.abstractmethod
    def time(self) -> float:
        """Seconds of robot time since reset."""

    @abc.abstractmethod
    def step(self, cables, stage=None, tip_force=None) -> PlantSamples:
        """Send commands for n ticks: cables (n, cables) or (cables,) mm; stage (n,) mm; tip_force (n, 3) or (3,) N."""

    def set_obstacles(self, obstacles: list[Obstacle]) -> None:
        """Place rigid obstacles in the world (simulators only)."""
        raise NotImplementedError(f"{type(self).__name__} cannot place obstacles: they are physical")

    @abc.abstractmethod
    def home_cables(self) -> np.ndarray:
        """The (cables,) take-up in mm where the straight robot holds its working pretension: its length is the
        plant's cable count."""

    @abc.abstractmethod
    def describe(self) -> dict:
        """"plant", "identity", "calibration" (and, for the built-in simulator, "robot_config"): see the module."""

    @property
    def segments(self) -> list[list[int]]:
        """The cables (0-based) of each segment, base segment first; one segment of every cable unless a plant
        says otherwise. The collector moves each segment over its own (x, y, c) surface."""
        return [list(range(len(self.home_cables())))]

    @property
    def limits(self) -> PlantLimits | None:
        """The command travel and safe tension; None: not stated, and the collector refuses such a plant."""
        return None

    def power_cycle(self, seed: int) -> bool:
        """Restart the robot as at power-on (straight, at rest, at home), if this plant can; returns whether it did.

        A collection calls it so that training sees the starts the firmware sees: a robot just switched on and an
        LSTM at zero state. `time` starts again from zero. A real robot cannot be switched off from here."""
        return False

    def close(self) -> None:
        """Release the connection, if any."""


def plant_identity(description: dict | None) -> dict | None:
    """What robot a plant description (or a recording's meta["plant"]) is of; None when it does not say.

    The built-in simulator is identified by its configuration; a recording made through SITL by the simulated
    robot behind the firmware; any other plant by its own "identity"."""
    if not description:
        return None
    if description.get("identity") is not None:
        return description["identity"]
    if description.get("robot_config") is not None:
        return {"robot_config": description["robot_config"]}
    if description.get("sitl"):
        return plant_identity(description["sitl"])
    return None


ROBOT_ID_BYTES = 8
UNKNOWN_ROBOT_ID = bytes(ROBOT_ID_BYTES)


def robot_id(identity: dict | None) -> bytes:
    """8 bytes naming a robot identity (plant_identity's), as a weight blob carries it; all zero when unknown.

    A hash of the identity written canonically: keys sorted, numbers as floats (a config read from TOML and the
    same one read back from JSON may hold 2 and 2.0), so that equal identities always give equal ids."""
    import hashlib
    import json

    if identity is None:
        return UNKNOWN_ROBOT_ID

    def canonical(value):
        if isinstance(value, dict):
            return {str(k): canonical(v) for k, v in value.items()}
        if isinstance(value, (list, tuple)):
            return [canonical(v) for v in value]
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        return value

    text = json.dumps(canonical(identity), sort_keys=True, separators=(",", ":"), default=str)
    digest = hashlib.sha256(text.encode()).digest()[:ROBOT_ID_BYTES]
    return digest if digest != UNKNOWN_ROBOT_ID else b"\x01" + digest[1:]  # all zero means "unknown"


class PlantSpecError(ValueError):
    """A --plant that names nothing usable."""


def load_plant(spec: str):
    """The plant class (or factory) a spec names: "package.module:Class", or the name of an entry point in the
    group tendon_compliance.plants. Called as `cls(seed=...)`, it must give a Plant."""
    from importlib.metadata import entry_points

    spec = spec.strip()
    if ":" in spec:
        module_name, _, attr = spec.partition(":")
        if not module_name or not attr:
            raise PlantSpecError(f"--plant '{spec}': write it as module:Class")
        try:
            module = importlib.import_module(module_name)
        except ImportError as exc:
            raise PlantSpecError(f"--plant '{spec}': cannot import {module_name} ({exc})") from None
        target = module
        for part in attr.split("."):
            if not hasattr(target, part):
                raise PlantSpecError(f"--plant '{spec}': {module_name} has no {attr}")
            target = getattr(target, part)
    else:
        found = [ep for ep in entry_points(group=ENTRY_POINT_GROUP) if ep.name == spec]
        if not found:
            names = sorted({ep.name for ep in entry_points(group=ENTRY_POINT_GROUP)})
            raise PlantSpecError(f"--plant '{spec}': no such plant (module:Class, or one of the installed "
                                 f"{ENTRY_POINT_GROUP} entry points: {', '.join(names) or 'none'})")
        try:
            target = found[0].load()
        except Exception as exc:  # noqa: BLE001 - whatever a third-party plugin raises on import, one line
            raise PlantSpecError(f"--plant '{spec}': its entry point {found[0].value} does not load ({exc})") from None
    if inspect.isclass(target) and not issubclass(target, Plant):
        raise PlantSpecError(f"--plant '{spec}': {target.__name__} is not a host.plant.Plant")
    if not callable(target):
        raise PlantSpecError(f"--plant '{spec}': not a class or factory")
    try:
        inspect.signature(target).bind(seed=0)
    except TypeError:
        raise PlantSpecError(f"--plant '{spec}': it must accept a keyword argument seed") from None
    except ValueError:
        pass  # no signature to inspect (a builtin): found out when called
    return target


def make_plant(factory, seed: int, rate_hz: float | None = None) -> Plant:
    """One plant from a load_plant() result, checked to be a Plant. rate_hz: the control rate a caller runs at
    (SITL, the experiments); passed as `rate_hz=` when the factory takes it, else the plant's own must match."""
    kwargs = {"seed": int(seed)}
    if rate_hz is not None:
        try:
            inspect.signature(factory).bind(seed=0, rate_hz=rate_hz)
            kwargs["rate_hz"] = rate_hz
        except TypeError:
            pass  # a plant with a fixed rate: the check below says so if it is not this one
        except ValueError:
            pass
    plant = factory(**kwargs)
    if not isinstance(plant, Plant):
        raise PlantSpecError(f"the plant factory gave a {type(plant).__name__}, not a host.plant.Plant")
    if rate_hz is not None and abs(float(plant.rate_hz) - float(rate_hz)) > 1e-9:
        plant.close()  # refused: a real robot's connection is not left open
        raise PlantSpecError(f"the plant runs at {float(plant.rate_hz):g} Hz and takes no rate_hz, but "
                             f"{float(rate_hz):g} Hz was asked for")
    return plant


def cables_of(make: Callable[[], Plant]) -> int:
    """The cable count of the plant `make()` builds, probed and closed again: for what is sized before any run
    starts, such as the firmware build."""
    probe = make()
    try:
        return len(probe.home_cables())
    finally:
        probe.close()


def plant_at(spec: str, seed: int, rate_hz: float) -> Plant:
    """The plant a spec names (load_plant), made for `seed` at `rate_hz`: what a worker process rebuilds from the
    spec's text, since a plant factory itself need not pickle."""
    return make_plant(load_plant(spec), seed, rate_hz)
