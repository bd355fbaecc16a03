"""Make `pio run -e native` work without PlatformIO's registry: seed tool-scons and a local 'native' platform if missing.

Run with the project's virtualenv Python (tools/setup.sh does). It does nothing for a package that is already
installed, so a machine with the official packages keeps them. Why by hand: the registry is unreachable on the
project machines and PlatformIO has no offline mirror option; the pieces themselves come from PyPI (scons) and
from tools/pio-native.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import SCons
from platformio.dependencies import get_core_dependencies
from platformio.package.manager.platform import PlatformPackageManager
from platformio.package.manager.tool import ToolPackageManager
from platformio.package.meta import PackageSpec

HERE = Path(__file__).resolve().parent
LOCAL_NATIVE = HERE / "pio-native"


def _scons_version_for_platformio(requirement: str) -> str:
    """'~4.41101.0' -> '4.41101.0': the version PlatformIO encodes SCons 4.11.1 as."""
    return requirement.lstrip("~^=<> ")


def seed_tool_scons() -> str:
    requirement = get_core_dependencies()["tool-scons"]
    spec = PackageSpec(owner="platformio", name="tool-scons", requirements=requirement)
    manager = ToolPackageManager()
    if manager.get_package(spec):
        return "tool-scons: already installed"
    version = _scons_version_for_platformio(requirement)
    target = Path(manager.package_dir) / "tool-scons"
    if target.exists():
        shutil.rmtree(target)
    target.mkdir(parents=True)
    # the SCons package from the virtualenv (a pinned PyPI dependency), copied so the tool outlives the venv
    shutil.copytree(Path(SCons.__file__).parent, target / "SCons")
    (target / "scons.py").write_text(
        '"""SCons launcher for PlatformIO, seeded from the PyPI scons wheel by tools/pio_offline.py."""\n'
        "import os\nimport sys\n\n"
        "sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))\n"
        "import SCons.Script.Main  # noqa: E402\n\n"
        "if __name__ == '__main__':\n    SCons.Script.Main.main()\n")
    (target / "package.json").write_text(json.dumps(
        {"name": "tool-scons", "version": version, "description": "SCons build tool (seeded offline)",
         "keywords": ["build tool"], "system": "*"}, indent=2))
    (target / ".piopm").write_text(json.dumps(
        {"type": "tool", "name": "tool-scons", "version": version,
         "spec": {"owner": "platformio", "id": None, "name": "tool-scons", "requirements": requirement,
                  "uri": None}}))
    if not manager.get_package(spec):
        raise SystemExit("pio_offline: seeded tool-scons is not recognised by PlatformIO")
    return f"tool-scons: seeded {version} from SCons {SCons.__version__}"


def install_native_platform() -> str:
    if PlatformPackageManager().get_package("native"):
        return "platform native: already installed"
    pio = Path(sys.executable).with_name("pio")
    result = subprocess.run([str(pio), "pkg", "install", "-g", "-p", f"file://{LOCAL_NATIVE}"],
                            capture_output=True, text=True)
    if result.returncode != 0:
        raise SystemExit(f"pio_offline: installing the local native platform failed: {result.stderr.strip()}")
    return "platform native: installed the local stand-in from tools/pio-native"


def main() -> None:
    print(seed_tool_scons())
    print(install_native_platform())


if __name__ == "__main__":
    main()
