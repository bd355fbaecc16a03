"""Loads, overrides and validates the simulated robot's parameters from robot.toml, converting every value to SI."""

from __future__ import annotations

import copy
import functools
import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import pint

DEFAULT_CONFIG_NAME = "robot.toml"
PRESET_DIR = "presets"  # named robot configurations: `--robot-config paper-like` is presets/paper_like.toml
_ENTRY_KEYS = {"value", "unit", "min", "max", "source"}


class ConfigError(ValueError):
    """A robot configuration problem; the message names the offending key."""


@functools.cache
def _units() -> pint.UnitRegistry:
    return pint.UnitRegistry()


def _default_document() -> dict[str, Any]:
    text = resources.files("host.sim").joinpath(DEFAULT_CONFIG_NAME).read_text(encoding="utf-8")
    return tomllib.loads(text)


@dataclass(frozen=True)
class Parameter:
    """One parameter: the value in the file's unit, and its SI magnitude."""

    key: str
    value: float | tuple[float, ...]
    unit: str
    si: float | tuple[float, ...]
    source: str


def _to_si(key: str, value: Any, unit: str, target_unit: str) -> tuple[Any, Any]:
    """Convert `value` given in `unit` to SI, checking it has the dimension of `target_unit`."""
    ureg = _units()
    try:
        given = ureg.Unit(unit) if unit else ureg.dimensionless
        target = ureg.Unit(target_unit) if target_unit else ureg.dimensionless
    except (pint.errors.UndefinedUnitError, AttributeError, TypeError, ValueError):
        raise ConfigError(f"robot config key '{key}': unknown unit '{unit}'") from None
    if given.dimensionality != target.dimensionality:
        raise ConfigError(
            f"robot config key '{key}': unit '{unit or 'dimensionless'}' is not a unit of "
            f"'{target_unit or 'dimensionless'}'"
        )
    values = value if isinstance(value, list) else [value]
    for v in values:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ConfigError(f"robot config key '{key}': value {v!r} is not a finite number")
    in_target = [ureg.Quantity(float(v), given).to(target).magnitude for v in values]
    si = [ureg.Quantity(float(v), given).to_base_units().magnitude for v in values]
    if isinstance(value, list):
        return tuple(in_target), tuple(si)
    return in_target[0], si[0]


def _merge(default: dict, override: dict, origin: str) -> dict:
    merged = copy.deepcopy(default)
    for section, entries in override.items():
        if section not in default:
            raise ConfigError(f"robot config {origin}: unknown section '[{section}]'")
        if not isinstance(entries, dict):
            raise ConfigError(f"robot config {origin}: '{section}' must be a [section] table")
        for name, entry in entries.items():
            key = f"{section}.{name}"
            if name not in default[section]:
                raise ConfigError(f"robot config {origin}: unknown key '{key}'")
            if not isinstance(entry, dict):
                raise ConfigError(f"robot config key '{key}': give a table {{ value = ..., unit = \"...\" }}")
            unknown = set(entry) - _ENTRY_KEYS
            if unknown:
                raise ConfigError(f"robot config key '{key}': unknown field(s) {sorted(unknown)}")
            if "value" not in entry:
                raise ConfigError(f"robot config key '{key}': missing value")
            if "unit" not in entry:
                raise ConfigError(f"robot config key '{key}': missing unit (expected a unit of '{default[section][name]['unit']}')")
            merged[section][name] = {**default[section][name], "value": entry["value"], "unit": entry["unit"]}
    return merged


class RobotConfig:
    """Validated parameters. `cfg.si("servo.travel")` gives metres; `cfg.params` keeps file units."""

    def __init__(self, document: dict[str, Any], schema: dict[str, Any], origin: str):
        self.origin = origin
        self.params: dict[str, Parameter] = {}
        self._optional: dict[str, tuple] = {}  # optional key -> (default, unit): left out of as_document() at that value
        for section, entries in schema.items():
            for name, spec in entries.items():
                key = f"{section}.{name}"
                if spec.get("optional"):
                    self._optional[key] = (spec["value"], spec.get("unit", ""))
                entry = document[section][name]
                if "value" not in entry:
                    raise ConfigError(f"robot config key '{key}': missing value")
                value, unit = entry["value"], entry.get("unit", "")
                if isinstance(spec["value"], list) != isinstance(value, list) or (
                    isinstance(value, list) and len(value) != len(spec["value"]) and not spec.get("per_tendon")
                ):
                    shape = f"a list of {len(spec['value'])}" if isinstance(spec["value"], list) else "a single number"
                    raise ConfigError(f"robot config key '{key}': expected {shape}")
                in_spec_unit, si = _to_si(key, value, unit, spec["unit"])
                for v in in_spec_unit if isinstance(in_spec_unit, tuple) else (in_spec_unit,):
                    if "min" in spec and v < spec["min"] - 1e-12 * abs(spec["min"]):
                        raise ConfigError(f"robot config key '{key}': {v:g} {spec['unit']} is below the minimum {spec['min']:g}")
                    if "max" in spec and v > spec["max"] + 1e-12 * abs(spec["max"]):
                        raise ConfigError(f"robot config key '{key}': {v:g} {spec['unit']} is above the maximum {spec['max']:g}")
                    if isinstance(spec["value"], int) and not isinstance(spec["value"], bool) and v != int(v):
                        raise ConfigError(f"robot config key '{key}': {v:g} must be a whole number")
                self.params[key] = Parameter(key, value if not isinstance(value, list) else tuple(value), unit, si, spec.get("source", ""))
        self._size_per_tendon(schema)
        self._check_consistency()

    @property
    def segments(self) -> int:
        return int(self.si("geometry.segments"))

    @property
    def tendon_count(self) -> int:
        """Cables of the robot: segments x tendons_per_segment (3 for the paper's robot)."""
        return self.segments * int(self.si("geometry.tendons_per_segment"))

    def _size_per_tendon(self, schema: dict[str, Any]) -> None:
        """Per-tendon lists hold one value per cable. One left at its 3-cable default on a robot with more cables
        repeats that default for each segment (its wiring: straight through); any other length is refused."""
        n = self.tendon_count
        per_segment = int(self.si("geometry.tendons_per_segment"))
        if (self.si("geometry.disk_count") - 1) % self.segments:
            raise ConfigError(f"robot config key 'geometry.segments': {self.segments} segments cannot share the "
                              f"{int(self.si('geometry.disk_count')) - 1} sub-segments of geometry.disk_count equally")
        for section, entries in schema.items():
            for name, spec in entries.items():
                key = f"{section}.{name}"
                p = self.params[key]
                if not spec.get("per_tendon") or len(p.value) == n:
                    continue
                if list(p.value) != spec["value"]:
                    raise ConfigError(f"robot config key '{key}': expected a list of {n} (one per cable), "
                                      f"not {len(p.value)}")
                if key == "wiring.gauge_channel":
                    value = tuple(range(1, n + 1))
                elif section == "wiring":
                    value = (p.value[0],) * n
                else:
                    value = tuple(p.value[i % len(p.value)] for i in range(per_segment * self.segments))
                self.params[key] = Parameter(key, value, p.unit, _to_si(key, list(value), p.unit, spec["unit"])[1],
                                             p.source)

    def si(self, key: str):
        return self.params[key].si

    def _check_consistency(self) -> None:
        if self.si("tendons.kinetic_friction") > self.si("tendons.static_friction"):
            raise ConfigError("robot config key 'tendons.kinetic_friction': must not exceed tendons.static_friction")
        steps_per_sample = self.si("sensor.sample_rate") * self.si("simulation.timestep")
        if abs(steps_per_sample - round(steps_per_sample)) > 1e-6 or round(steps_per_sample) < 1:
            raise ConfigError("robot config key 'simulation.timestep': must be a whole number of sensor samples")
        steps_per_tick = 1.0 / (self.si("sensor.control_rate") * self.si("simulation.timestep"))
        if abs(steps_per_tick - round(steps_per_tick)) > 1e-6 or round(steps_per_tick) < 1:
            raise ConfigError("robot config key 'sensor.control_rate': its period must be a whole number of simulation timesteps")
        if self.si("tendons.taut_position") >= self.si("servo.travel"):
            raise ConfigError("robot config key 'tendons.taut_position': must lie inside servo.travel")
        direction = self.si("environment.gravity_direction")
        if math.fsum(d * d for d in direction) < 1e-12:
            raise ConfigError("robot config key 'environment.gravity_direction': must not be the zero vector")
        if self.si("environment.slow_period_min") > self.si("environment.slow_period_max"):
            raise ConfigError("robot config key 'environment.slow_period_min': must not exceed environment.slow_period_max")
        n = self.tendon_count
        if sorted(self.si("wiring.gauge_channel")) != list(range(1, n + 1)):
            names = "1, 2, 3" if n == 3 else f"1..{n}"
            raise ConfigError(f"robot config key 'wiring.gauge_channel': must be a permutation of {names} (one channel per gauge)")
        adc_max = 2 ** int(self.si("sensor.adc_bits")) - 1
        if any(v != int(v) or v > adc_max for v in self.si("wiring.stuck_counts")):
            raise ConfigError(f"robot config key 'wiring.stuck_counts': each must be -1 (working) or whole counts 0..{adc_max}")
        if any(v not in (-1, 1) for v in self.si("wiring.servo_direction")):
            raise ConfigError("robot config key 'wiring.servo_direction': each must be 1 or -1 (reversed)")

    def with_overrides(self, overrides: dict[str, tuple[Any, str]]) -> "RobotConfig":
        """A copy with `{"section.key": (value, unit)}` replaced, validated the same way as a file."""
        doc: dict[str, dict] = {}
        for key, (value, unit) in overrides.items():
            section, _, name = key.partition(".")
            doc.setdefault(section, {})[name] = {"value": value, "unit": unit}
        return _build(self.as_document(), doc, "overrides")

    def as_document(self) -> dict[str, Any]:
        """The parameters in their file units, as a TOML-shaped dict (for recording metadata)."""
        doc: dict[str, dict] = {}
        for key, p in self.params.items():
            section, _, name = key.partition(".")
            value = list(p.value) if isinstance(p.value, tuple) else p.value
            if self._optional.get(key) == (value, p.unit):
                continue  # a bench effect at its default: the document stays that of the robot before it existed
            doc.setdefault(section, {})[name] = {"value": value, "unit": p.unit}
        return doc


def _build(base: dict, override: dict | None, origin: str) -> RobotConfig:
    schema = _default_document()
    merged = _merge(schema, base, "defaults") if base != schema else schema
    if override:
        merged = _merge(merged, override, origin)
    return RobotConfig(merged, schema, origin)


def config_from_document(document: dict[str, Any], origin: str = "recording") -> RobotConfig:
    """A configuration from the dict `RobotConfig.as_document()` wrote (e.g. into a recording's metadata)."""
    return _build(_default_document(), document, origin)


def preset_names() -> list[str]:
    """Names of the bundled robot presets, as given to `--robot-config` (`paper-like`)."""
    folder = resources.files("host.sim").joinpath(PRESET_DIR)
    return sorted(f.name[:-5].replace("_", "-") for f in folder.iterdir() if f.name.endswith(".toml"))


def _preset_text(name: str) -> str | None:
    """The TOML text of the bundled preset `name`, or None when there is none of that name."""
    key = name.replace("_", "-")
    if not key or any(c in key for c in "/\\.") or key not in preset_names():
        return None
    return resources.files("host.sim").joinpath(PRESET_DIR, key.replace("-", "_") + ".toml").read_text(encoding="utf-8")


TUBE_DIR = "presets/tubes"


def tube_names() -> list[str]:
    """Names of the bundled tubes, as given to `--tube` (`two-segment-s-tube`)."""
    folder = resources.files("host.sim").joinpath(TUBE_DIR)
    return sorted(f.name[:-5].replace("_", "-") for f in folder.iterdir() if f.name.endswith(".toml"))


def load_tube_config(spec: str | Path) -> "RobotConfig":
    """The default robot with the [tube] of a TOML file, or of a bundled tube (tube_names); ConfigError when it holds
    anything but [tube] entries (a tube changes the experiment, not the robot, whose identity stays its own)."""
    key = str(spec).replace("_", "-")
    if not Path(spec).exists() and key in tube_names():
        text, what = (resources.files("host.sim").joinpath(TUBE_DIR, key.replace("-", "_") + ".toml")
                      .read_text(encoding="utf-8"), f"tube '{spec}'")
    else:
        try:
            text, what = Path(spec).read_text(encoding="utf-8"), f"tube file '{spec}'"
        except FileNotFoundError:
            raise ConfigError(f"tube file '{spec}' does not exist (or name a bundled tube: "
                              f"{', '.join(tube_names())})") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"tube file '{spec}' cannot be read: {exc}") from None
    try:
        override = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{what} is not valid TOML: {exc}") from None
    if set(override) - {"tube"}:
        raise ConfigError(f"{what} may hold only a [tube] section, not [{', '.join(sorted(set(override) - {'tube'}))}]")
    return _build(_default_document(), override, what)


def load_config(path: str | Path | None = None) -> RobotConfig:
    """The default robot, with the entries of the TOML file at `path` (if given) overriding it. A `path` that is
    no file but the name of a bundled preset (`paper-like`) loads that preset."""
    schema = _default_document()
    if path is None:
        return RobotConfig(schema, schema, "defaults")
    preset = None if Path(path).exists() else _preset_text(str(path))
    if preset is not None:
        return _build(schema, tomllib.loads(preset), f"preset '{path}'")
    path = Path(path)
    try:
        override = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"robot config file '{path}' does not exist (or name a preset: {', '.join(preset_names())})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"robot config file '{path}' cannot be read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"robot config file '{path}' is not valid TOML: {exc}") from None
    return _build(schema, override, f"file '{path}'")
