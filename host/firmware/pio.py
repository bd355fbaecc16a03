"""Building and running the firmware through PlatformIO from Python (tests, benchmarks, `host` commands).

PlatformIO is called with its upgrade check and telemetry off: both reach for the internet, and on a machine
without it they only add delay.
"""

from __future__ import annotations

import contextlib
import functools
import os
import shutil
import subprocess
import sys
from pathlib import Path

from host._checkout import ROOT, checkout  # noqa: F401  (re-exported for the firmware tools)
from host._extras import MissingExtra


class BuildError(RuntimeError):
    """PlatformIO could not build; the message ends with the compiler's last lines."""


def pio_executable() -> str:
    """PlatformIO's `pio` beside this Python (the firmware extra), else one on PATH."""
    beside = Path(sys.executable).with_name("pio")
    if beside.exists():
        return str(beside)
    if shutil.which("pio") is None:
        raise MissingExtra("platformio", "firmware")
    return "pio"


def pio_env(extra: dict | None = None) -> dict:
    env = dict(os.environ)
    env.update({"PLATFORMIO_DISABLE_UPGRADE_CHECK": "true", "PLATFORMIO_SETTING_ENABLE_TELEMETRY": "No"})
    env.update(extra or {})
    return env


# the cable counts platformio.ini has envs for: ENV for three, ENV_6 for six (its [six_cables] flags)
ENV_CABLES = (3, 6)


def env_for(base: str, cables: int = 3) -> str:
    """The platformio.ini env of `base` (native, qemu_netduinoplus2, a board) built for `cables` cables; ValueError
    in one line for a count without one."""
    if cables not in ENV_CABLES:
        raise ValueError(f"platformio.ini has firmware envs for {' and '.join(map(str, ENV_CABLES))} cables, not "
                         f"{cables} (the core takes 1 to 6: add an env with -DTC_CABLES={cables})")
    return base if cables == 3 else f"{base}_{cables}"


@functools.lru_cache(maxsize=None)  # platformio.ini is parsed once per env and process
def _build_flags(env: str) -> tuple[str, ...]:
    from platformio.project.config import ProjectConfig

    from platformio import fs

    with fs.cd(str(ROOT)):
        return tuple(" ".join(ProjectConfig(str(ROOT / "platformio.ini"), parse_extra=False)
                              .get(f"env:{env}", "build_flags")).split())


def compiled_weights_dir(cables: int = 3) -> Path:
    """The folder of the weights a build of `cables` compiles in (weights.bin beside its default_weights.h), as
    platformio.ini says: TC_DEFAULT_WEIGHTS_HEADER under one of its -I folders, else firmware/weights."""
    flags = _build_flags(env_for("native", cables))
    header = next((f.split("=", 1)[1].strip('\\"') for f in flags if f.startswith("-DTC_DEFAULT_WEIGHTS_HEADER=")),
                  None)
    if header is None:
        return ROOT / "firmware" / "weights"
    folders = [ROOT / f[2:] for f in flags if f.startswith("-I")]
    return next((d / header for d in folders if (d / header).exists()), folders[-1] / header).parent


def build(env_name: str = "native", build_dir: str | Path | None = None, defines: dict | None = None) -> Path:
    """`pio run -e ENV`; returns the built program. `defines` become -D flags, `build_dir` keeps such builds apart."""
    root = checkout()
    extra = {}
    if build_dir is not None:
        extra["PLATFORMIO_BUILD_DIR"] = str(Path(build_dir).resolve())
    if defines:
        extra["PLATFORMIO_BUILD_FLAGS"] = " ".join(f"-D{k}={v}" for k, v in defines.items())
    out = Path(build_dir).resolve() if build_dir is not None else ROOT / ".pio" / "build"
    with build_lock(out, env_name):
        for attempt in range(2):
            result = subprocess.run([pio_executable(), "run", "-e", env_name], cwd=root, env=pio_env(extra),
                                    capture_output=True, text=True)
            said = (result.stdout + result.stderr).strip()
            # A compile error always prints; a pio that exits having printed nothing never reached the compiler
            # (seen once under CI with every worker building), so it is run once more before the build is refused.
            if result.returncode == 0 or said:
                break
    if result.returncode != 0:
        tail = "\n".join(said.splitlines()[-15:]) or "(PlatformIO printed nothing)"
        raise BuildError(f"pio run -e {env_name} failed (exit {result.returncode}):\n{tail}")
    return out / env_name / "program"


@contextlib.contextmanager
def build_lock(directory: Path, name: str):
    """Held while one build writes `directory`/`name`: two builds of the same env at once (two commands, or two test
    workers) would race on its objects and relink a program another is running; the second waits, then finds it up
    to date. filelock rather than fcntl: the same lock on Windows."""
    from filelock import FileLock

    directory.mkdir(parents=True, exist_ok=True)
    with FileLock(str(directory / f".{name}.lock")):
        yield
