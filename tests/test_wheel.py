"""The built wheel works outside the checkout: it carries the schema and the simulator's TOML, and names missing extras."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import tomllib
import zipfile
from importlib import metadata
from pathlib import Path

import pytest

from host.firmware.pio import ROOT

# Import names of the optional extras: left out of the test venv, so it is a core-only install (pyproject.toml).
OPTIONAL = ("platformio", "SCons", "unicorn", "elftools", "mkdocs", "material")
# What a wheel is built from: what an sdist of the project would hold for the `host` package.
SOURCES = ("pyproject.toml", "setup.py", "README.md", "host", "firmware/protocol")


def _setuptools_major() -> int | None:
    try:
        return int(metadata.version("setuptools").split(".")[0])
    except metadata.PackageNotFoundError:
        return None


def _optional(entry: str) -> bool:
    """A site-packages entry (package, module or dist-info) of an optional dependency, or this project itself."""
    stem = entry.split("-")[0].split(".")[0].lower()
    return (stem in {m.lower() for m in OPTIONAL} or stem in {"pyelftools", "tendon_compliance"}
            or stem.startswith(("nvidia", "__editable__", "mkdocs")) or entry.endswith(".pth"))


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(venv python, venv bin, wheel path): the wheel built from a copy of the sources, installed with --no-deps into
    a fresh venv that sees this .venv's core dependencies but none of the optional ones."""
    major = _setuptools_major()
    if major is None or major < 77:  # the build backend pyproject.toml asks for; the build runs without isolation
        pytest.skip(f"setuptools >= 77 is not installed here (found {major}): the wheel cannot be built offline")
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    for rel in SOURCES:
        if (ROOT / rel).is_dir():
            shutil.copytree(ROOT / rel, src / rel, ignore=shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc"))
        else:
            (src / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / rel, src / rel)
    dist = tmp / "dist"
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "--no-build-isolation",
                            "--no-index", "-q", "-w", str(dist)], capture_output=True, text=True, timeout=300)
    assert build.returncode == 0, build.stderr[-3000:]
    wheel = next(dist.glob("tendon_compliance-*.whl"))

    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
    # the core dependencies from this .venv, one symlink each, so the optional ones are really absent
    core = tmp / "core-site"
    core.mkdir()
    here = Path(sysconfig.get_paths()["purelib"])
    for entry in here.iterdir():
        if not _optional(entry.name):
            (core / entry.name).symlink_to(entry)
    site = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               capture_output=True, text=True, check=True).stdout.strip())
    (site / "core_deps.pth").write_text(f"{core}\n")
    inst = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "--no-index",
                           "-q", str(wheel)], capture_output=True, text=True, timeout=300)
    assert inst.returncode == 0, inst.stderr[-3000:]
    return py, venv / "bin", wheel


def _run(args, cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess:
    """A command in the test venv, from a folder outside the checkout, with nothing of the checkout on its path."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    env["PYTHONNOUSERSITE"] = "1"
    return subprocess.run([str(a) for a in args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


def test_the_wheel_carries_every_module_the_schema_and_the_simulators_toml(installed):
    _, _, wheel = installed
    names = set(zipfile.ZipFile(wheel).namelist())
    wanted = {p.relative_to(ROOT).as_posix() for p in (ROOT / "host").rglob("*")
              if p.suffix in (".py", ".toml") and "__pycache__" not in p.parts}
    assert wanted - names == set()
    assert "host/protocol_data/messages.toml" in names
    shipped = zipfile.ZipFile(wheel).read("host/protocol_data/messages.toml")
    assert shipped == (ROOT / "firmware" / "protocol" / "messages.toml").read_bytes()
    meta = zipfile.ZipFile(wheel).read(next(n for n in names if n.endswith(".dist-info/METADATA"))).decode()
    assert "License-Expression: MIT" in meta  # the SPDX form that needs setuptools >= 77
    extras = {line.split(":", 1)[1].strip() for line in meta.splitlines() if line.startswith("Provides-Extra:")}
    assert {"firmware", "docs", "dev"} <= extras
    core = [line for line in meta.splitlines() if line.startswith("Requires-Dist:") and "extra ==" not in line]
    assert all(any(line.startswith(f"Requires-Dist: {d}") for line in core) for d in ("torch", "onnx", "numpy"))


def test_the_installed_package_loads_schema_and_presets_from_itself(installed, tmp_path):
    py, _, _ = installed
    probe = """if True:
        import json, host
        from host.protocol import schema as protocol_schema
        from host.protocol import messages as protocol_messages
        from host.sim import load_config
        from host.sim.config import preset_names
        import host.cli, host.data.collect, host.data.summary, host.board.doctor, host.protocol.link, host.plant, host.board.serial_plant, host.sim.sweep
        schema = protocol_schema.load()
        print(json.dumps({"host": host.__file__, "schema_path": str(protocol_schema.SCHEMA_PATH),
                          "hash": schema.hash, "generated_hash": protocol_messages.SCHEMA_HASH,
                          "baud": schema.link_baud, "presets": preset_names(),
                          "paper_like": repr(load_config("paper-like")) != repr(load_config())}))
    """
    r = _run([py, "-c", probe], tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    got = json.loads(r.stdout)
    venv = py.parent.parent
    assert Path(got["host"]).is_relative_to(venv)  # the wheel's copy, not the checkout
    assert Path(got["schema_path"]).is_relative_to(venv)
    assert got["hash"] == got["generated_hash"]  # the shipped schema is the one the messages were generated from
    local = sorted(f.stem.replace("_", "-") for f in (ROOT / "host" / "sim" / "presets").glob("*.toml"))
    assert got["presets"] == local and "paper-like" in local
    assert got["paper_like"]


def test_a_command_needing_a_missing_extra_names_it_in_one_line(installed, tmp_path):
    _, bin_, _ = installed
    assert _run([bin_ / "host", "--version"], tmp_path).returncode == 0
    for args, extra in ((["bench", "firmware"], "firmware"),):
        r = _run([bin_ / "host", *args], tmp_path)
        assert r.returncode == 2, r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
        assert f"host {args[0]}" in lines[0] and f"pip install 'tendon-compliance[{extra}]'" in lines[0]


def test_building_firmware_from_the_wheel_says_it_needs_a_checkout(installed, tmp_path):
    py, _, _ = installed
    r = _run([py, "-c", "from host.firmware.pio import build; build()"], tmp_path)
    assert r.returncode != 0 and "NeedsCheckout" in r.stderr and "clone of the repository" in r.stderr
    r = _run([py, "-m", "host.firmware.codegen"], tmp_path)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "clone" in r.stderr, r.stderr


def test_build_requirements_ask_for_the_setuptools_the_license_field_needs():
    doc = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert any(req.replace(" ", "").startswith("setuptools>=") and int(req.split(">=")[1].split(".")[0]) >= 77
               for req in doc["build-system"]["requires"])
    assert doc["project"]["license"] == "MIT"


def _names(requirements: list[str]) -> set[str]:
    return {re.match(r"[A-Za-z0-9._-]+", r).group(0).lower() for r in requirements}


def test_every_optional_module_the_cli_explains_belongs_to_an_extra_that_brings_it():
    from host._extras import EXTRA_OF, PIP_NAME

    doc = tomllib.loads((ROOT / "pyproject.toml").read_text())
    extras = doc["project"]["optional-dependencies"]
    core = _names(doc["project"]["dependencies"])
    for module, extra in EXTRA_OF.items():
        dist = PIP_NAME.get(module, module).lower()
        assert dist in _names(extras[extra]), f"'{extra}' does not bring {dist}, yet the CLI says it does"
        assert dist not in core, f"{dist} is a core dependency, so no command can lack it"
    assert set(EXTRA_OF.values()) | {"dev"} == set(extras)
    # make test installs the whole union: dev names every other extra
    union = [r for r in extras["dev"] if r.startswith("tendon-compliance[")]
    assert len(union) == 1 and set(union[0].split("[")[1].rstrip("]").split(",")) == set(extras) - {"dev"}
    assert {"pytest", "hypothesis"} <= _names(extras["dev"])


def test_the_installed_package_collects_trains_evaluates_and_exports_outside_the_checkout(installed, tmp_path):
    # the done-when of `pip install .`: the whole learning chain from the wheel, no firmware tools, no checkout
    _, bin_, _ = installed
    host = bin_ / "host"
    steps = [
        ["collect", "--out", "rec", "--minutes", "8", "--seed", "3", "--quiet"],
        ["train", "--data", "rec", "--out", "m", "--hidden", "32", "--epochs", "2", "--threads", "1", "--quiet",
         "--deadband", "paper"],  # 8 min hold too few rests for the rest quantile
        ["evaluate", "m.pt", "rec"],
        ["export-weights", "m.pt", "--out", "weights", "--data", "rec"],
    ]
    for args in steps:
        r = _run([host, *args], tmp_path, timeout=600)
        assert r.returncode == 0, f"host {' '.join(args)}: {r.stderr[-2000:]}"
    blob = (tmp_path / "weights" / "weights.bin").read_bytes()
    assert len(blob) > 1000 and (tmp_path / "weights" / "default_weights.h").exists()
    assert not (ROOT / "weights").exists()  # written where asked, outside the checkout
