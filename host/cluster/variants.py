"""Collecting from many simulated robot variants as parallel jobs: robot config files or a randomisation spec in,
one ordinary recording per variant out."""

from __future__ import annotations

import json
import math
import tempfile
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from host.sim.config import ConfigError, RobotConfig, config_from_document, load_config

SPEC_KEYS = {"min", "max", "unit", "scale", "values"}


class VariantError(ValueError):
    """A variant list or randomisation spec that cannot be used; the message names the file and key."""


@dataclass(frozen=True)
class Variant:
    """One robot to record: a name (its recording's directory), its configuration as a document and what was drawn."""

    name: str
    document: dict
    origin: str
    drawn: dict = field(default_factory=dict)  # "section.key" -> (value, unit) for a randomised variant
    sources: tuple = ()  # the files it was made from (its --robot-config, or a spec and its base): never written over

    def config(self) -> RobotConfig:
        return config_from_document(self.document, origin=self.origin)


def from_files(paths: list[str]) -> list[Variant]:
    """A variant per --robot-config (a TOML file or a preset name), named after it ("soft", "paper-like")."""
    out, names = [], set()
    for path in paths:
        cfg = load_config(path)
        base = Path(path).stem.replace("_", "-") if Path(path).exists() else str(path)
        name, k = base, 2
        while name in names:  # the same stem from two folders: soft, soft-2
            name, k = f"{base}-{k}", k + 1
        names.add(name)
        out.append(Variant(name, cfg.as_document(), cfg.origin, sources=(str(path),) if Path(path).is_file() else ()))
    return out


def from_spec(path: str | Path, count: int | None = None, seed: int | None = None) -> list[Variant]:
    """`count` robots drawn from a randomisation spec (TOML). Top level: `count` and `seed` (the command line's
    win), `base` (a robot config file or preset the draws change; default the built-in robot). Each other table is a
    section of host/sim/robot.toml, each key in it a parameter with either
        { min = LO, max = HI, unit = "U" }                 uniform in [LO, HI] ("scale = 'log'": log-uniform)
        { values = [A, B, ...], unit = "U" }               one of these
    A per-tendon parameter (a list of 3) gets an independent draw per tendon. Every draw is validated like a
    --robot-config file, so a range outside a parameter's limits is refused by name."""
    path = Path(path)
    try:
        spec = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise VariantError(f"randomisation spec '{path}' does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise VariantError(f"randomisation spec '{path}' is not valid TOML: {exc}") from None
    count = count if count is not None else spec.pop("count", None)
    seed = seed if seed is not None else spec.pop("seed", 0)
    spec.pop("count", None), spec.pop("seed", None)
    if not isinstance(count, int) or count < 1:
        raise VariantError(f"randomisation spec '{path}': say how many robots, `count = N` or --count N")
    base_path = spec.pop("base", None)
    sources = tuple(str(f) for f in (path, base_path) if isinstance(f, str | Path) and Path(f).is_file())
    try:
        base = load_config(base_path)
    except ConfigError as exc:
        raise VariantError(f"randomisation spec '{path}': base: {exc}") from None
    draws = _draws(spec, base, path)
    if not draws:
        raise VariantError(f"randomisation spec '{path}' randomises nothing: add a [section] with key = "
                           "{ min = ..., max = ..., unit = \"...\" }")
    out = []
    for i in range(count):
        rng = np.random.default_rng([seed, i])
        drawn = {key: (draw(rng), unit) for key, (draw, unit) in draws.items()}
        try:
            cfg = base.with_overrides(drawn)
        except ConfigError as exc:
            raise VariantError(f"randomisation spec '{path}', robot {i}: {exc}") from None
        out.append(Variant(f"variant-{i:03d}", cfg.as_document(), f"spec '{path}' robot {i} (seed {seed})", drawn,
                           sources))
    return out


def _draws(spec: dict, base: RobotConfig, path: Path) -> dict:
    """"section.key" -> (draw(rng) -> value, unit) for every randomised parameter of the spec."""
    draws = {}
    for section, entries in spec.items():
        if not isinstance(entries, dict):
            raise VariantError(f"randomisation spec '{path}': '{section}' must be a [section] table")
        for name, entry in entries.items():
            key = f"{section}.{name}"
            if key not in base.params:
                raise VariantError(f"randomisation spec '{path}': unknown parameter '{key}' (see host/sim/robot.toml)")
            if not isinstance(entry, dict) or set(entry) - SPEC_KEYS or "unit" not in entry:
                raise VariantError(f"randomisation spec '{path}' key '{key}': give {{ min = ..., max = ..., unit = "
                                   "\"...\" }} or {{ values = [...], unit = \"...\" }}")
            per_tendon = isinstance(base.params[key].value, tuple)
            draws[key] = (_sampler(entry, key, path, 3 if per_tendon else None), entry["unit"])
    return draws


def _sampler(entry: dict, key: str, path: Path, size: int | None):
    where = f"randomisation spec '{path}' key '{key}'"
    if "values" in entry:
        values = entry["values"]
        if not isinstance(values, list) or not values or any(isinstance(v, list) for v in values):
            raise VariantError(f"{where}: values must be a non-empty list of numbers")
        def choose(rng):
            pick = [values[int(j)] for j in rng.integers(0, len(values), size or 1)]
            return pick if size else pick[0]
        return choose
    low, high = entry.get("min"), entry.get("max")
    if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in (low, high)) or low > high:
        raise VariantError(f"{where}: give numbers min <= max")
    log = entry.get("scale", "linear")
    if log not in ("linear", "log") or (log == "log" and low <= 0):
        raise VariantError(f"{where}: scale is 'linear' or 'log' (log needs min > 0)")
    whole = isinstance(low, int) and isinstance(high, int) and log == "linear"
    def uniform(rng):
        if whole:
            v = rng.integers(low, high + 1, size or 1)
        elif log == "log":
            v = np.exp(rng.uniform(math.log(low), math.log(high), size or 1))
        else:
            v = rng.uniform(low, high, size or 1)
        v = [int(x) if whole else float(x) for x in v]
        return v if size else v[0]
    return uniform


def as_toml(document: dict) -> str:
    """A robot configuration document as a --robot-config file."""
    lines = []
    for section, entries in document.items():
        lines.append(f"[{section}]")
        for name, e in entries.items():
            lines.append(f"{name} = {{ value = {json.dumps(e['value'])}, unit = {json.dumps(e['unit'])} }}")
        lines.append("")
    return "\n".join(lines)


def collect_variant(job: dict, _shared=None) -> dict:
    """One variant's collection into a scratch directory, returned as its files' bytes: the same on a cluster's
    worker, whose disk the caller cannot see, as here."""
    from host.data.collect import collect
    from host.sim import SimulatedRobot

    variant: Variant = job["variant"]
    cfg = variant.config()

    def factory(seed: int, run: int):  # as `host collect`'s simulator: each run of a recording its derived seed
        return SimulatedRobot(cfg, seed=int(np.random.SeedSequence([seed, run]).generate_state(1)[0]))

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "rec"
        result = collect(root, factory, job["seconds"], job["band"], seed=job["seed"], progress=False,
                         part_seconds=job["part_seconds"], recipe=job["recipe"])
        files = {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}
    return {"name": variant.name, "files": files, "rows": result.rows, "seconds": result.seconds,
            "wall_seconds": result.wall_seconds}


def check_outputs(out: Path, variants: list[Variant], overwrite: bool = False) -> None:
    """A VariantError unless collect_variants may write into `out`: no recording OUT/NAME there yet, no
    OUT/variants.json or OUT/NAME.toml (unless `overwrite`), and never a NAME.toml over a file a variant came from."""
    out = Path(out)
    taken = [v.name for v in variants if (out / v.name).exists()]
    if taken:
        raise VariantError(f"--out: '{out / taken[0]}' exists; give another --out")
    for v in variants:
        toml = out / f"{v.name}.toml"
        for source in v.sources:
            if toml.exists() and toml.samefile(source) or toml.resolve() == Path(source).resolve():
                raise VariantError(f"--out: '{toml}' would be written over '{source}', the robot config it is "
                                   "made from; give another --out")
    if overwrite:
        return
    for name in ["variants.json"] + [f"{v.name}.toml" for v in variants]:
        if (out / name).exists():
            raise VariantError(f"--out: '{out / name}' exists (an earlier collect-variants?); give another --out, "
                               "or --overwrite to replace it")


def collect_variants(out: Path, variants: list[Variant], seconds: float, band, engine, seed: int = 0,
                     part_seconds: float = 600.0, recipe: str = "coverage", on_done=None,
                     overwrite: bool = False) -> dict:
    """OUT/NAME/, an ordinary recording per variant (variant k gets seed + k), OUT/NAME.toml its robot as a
    --robot-config file, and OUT/variants.json the index. Each variant's collection is one job of `engine`.
    An existing recording is refused, and so are an existing OUT/variants.json and OUT/NAME.toml unless
    `overwrite`; a NAME.toml is never written over the file its variant came from."""
    out = Path(out)
    check_outputs(out, variants, overwrite)
    jobs = [{"variant": v, "seconds": seconds, "band": band, "seed": seed + k, "part_seconds": part_seconds,
             "recipe": recipe} for k, v in enumerate(variants)]
    index = []

    def write(i: int, result: dict) -> None:
        v = variants[i]
        root = out / v.name
        for rel, data in result["files"].items():
            (root / rel).parent.mkdir(parents=True, exist_ok=True)
            (root / rel).write_bytes(data)
        (out / f"{v.name}.toml").write_text(f"# robot of recording {v.name}: {v.origin}\n" + as_toml(v.document))
        if on_done:
            on_done(i, v, result)

    out.mkdir(parents=True, exist_ok=True)
    results = engine.map(collect_variant, jobs, on_result=write)
    for k, (v, r) in enumerate(zip(variants, results, strict=True)):
        index.append({"name": v.name, "recording": v.name, "robot_config": f"{v.name}.toml", "origin": v.origin,
                      "seed": seed + k, "rows": r["rows"], "seconds": r["seconds"],
                      "wall_seconds": r["wall_seconds"],
                      "drawn": {key: {"value": val, "unit": unit} for key, (val, unit) in v.drawn.items()}})
    doc = {"variants": index, "band": [band.low, band.high], "recipe": recipe}
    (out / "variants.json").write_text(json.dumps(doc, indent=1) + "\n")
    return doc
