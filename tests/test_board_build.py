"""The board build with PlatformIO's own packages: platform and toolchain pinned, the pinned GCC series the one
`host xbuild` builds with here, and firmware that does not depend on the toolchain's <arm_acle.h>."""

from __future__ import annotations

import re
import subprocess

import pytest

from host.firmware.pio import ROOT
from host.firmware.xbuild import PREFIX, STM32_ENVS, _get, env_flags, project_config


@pytest.fixture(scope="module")
def config():
    return project_config(ROOT / "platformio.ini")


@pytest.mark.parametrize("env", STM32_ENVS)
def test_the_platform_and_its_toolchain_are_pinned(config, env):
    assert re.fullmatch(r"platformio/ststm32 @ \d+\.\d+\.\d+", _get(config, f"env:{env}", "platform"))
    packages = _get(config, f"env:{env}", "platform_packages")
    toolchain = [p for p in packages if p.startswith("platformio/toolchain-gccarmnoneeabi")]
    assert len(toolchain) == 1 and re.fullmatch(r"\S+ @ ~1\.\d{5,6}\.0", toolchain[0]), packages


def test_the_pinned_gcc_series_is_the_one_xbuild_verifies(config):
    # PlatformIO encodes GCC a.b.c as 1.aabbcc (1.120301.0 is 12.3.1); xbuild's compiler must be the same major
    pinned = next(p for p in _get(config, "env:nucleo_f446re", "platform_packages") if "gccarmnoneeabi" in p)
    major = int(re.search(r"~1\.(\d+)\d{4}\.", pinned).group(1))
    local = subprocess.run([PREFIX + "gcc", "-dumpversion"], capture_output=True, text=True, check=True).stdout
    assert int(local.split(".")[0]) == major, (pinned, local)


def test_the_firmware_needs_no_arm_acle_header(tmp_path):
    # older GCC releases' arm_acle.h lacks __ssat and breaks in C++: a stand-in that fails on inclusion, found
    # before the toolchain's own, shows no source of the board images reaches for it
    (tmp_path / "arm_acle.h").write_text('#error "the firmware must not need <arm_acle.h>"\n')
    flags = env_flags("nucleo_f446re")
    assert "-mcpu=cortex-m4" in flags.compile  # the DSP paths (TC_DSP) are the ones compiled
    for src in flags.sources:
        r = subprocess.run([PREFIX + "g++", f"-I{tmp_path}", *flags.compile, "-fsyntax-only", str(src)],
                           capture_output=True, text=True)
        assert r.returncode == 0, f"{src.name}: {r.stderr.strip()[:400]}"
