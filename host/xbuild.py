"""Cross-building the STM32 envs of platformio.ini with Debian's arm-none-eabi toolchain, no PlatformIO registry.

The flags, sources and linker script come from platformio.ini itself (the one source of truth): `build_flags`
with its `${section.key}` references and `extends`, `custom_cpu_flags`, `custom_link_flags`, `build_src_filter`
and `board_build.ldscript`. Objects are rebuilt when a source, a header it includes or the flags change.
Written here rather than taken from PlatformIO because PlatformIO's STM32 platform and toolchain packages come
only from its registry.
"""

from __future__ import annotations

import configparser
import hashlib
import re
import shlex
import shutil
import subprocess
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from host.firmware import ROOT

PREFIX = "arm-none-eabi-"
STM32_ENVS = ("nucleo_f446re", "adafruit_feather_f405", "qemu_netduinoplus2")
BOARD_ENVS = STM32_ENVS[:2]
FLASH_ORIGIN = 0x08000000


class XbuildError(RuntimeError):
    """One line for the user (the compiler's own output follows on later lines)."""


@dataclass
class EnvFlags:
    name: str
    compile: list[str]
    link: list[str]
    sources: list[Path]
    ldscript: Path


@dataclass
class Image:
    env: str
    elf: Path
    bin: Path
    text: int
    data: int
    bss: int

    @property
    def flash(self) -> int:
        return self.text + self.data

    @property
    def ram(self) -> int:
        return self.data + self.bss


def _read_ini(path: Path) -> configparser.ConfigParser:
    ini = configparser.ConfigParser(interpolation=None, inline_comment_prefixes=(";",))
    ini.optionxform = str
    ini.read(path)
    return ini


def _option(ini, section: str, key: str, seen=()) -> str | None:
    """A key of a section as PlatformIO resolves it: own value, else `extends`, else [env]; `${s.k}` expanded."""
    if section in seen:
        raise XbuildError(f"platformio.ini: `extends` loops through [{section}]")
    value = None
    if ini.has_option(section, key):
        value = ini.get(section, key)
    elif ini.has_option(section, "extends"):
        for parent in ini.get(section, "extends").split(","):
            value = _option(ini, parent.strip(), key, seen + (section,))
            if value is not None:
                break
    if value is None and section.startswith("env:") and ini.has_option("env", key):
        value = ini.get("env", key)
    if value is None:
        return None

    def expand(m):
        ref_section, ref_key = m.group(1), m.group(2)
        resolved = _option(ini, ref_section, ref_key, seen + (section,))
        if resolved is None:
            raise XbuildError(f"platformio.ini: ${{{ref_section}.{ref_key}}} is not defined")
        return resolved

    return re.sub(r"\$\{([^}.]+)\.([^}]+)\}", expand, value)


def env_flags(env: str, ini_path: Path = ROOT / "platformio.ini") -> EnvFlags:
    ini = _read_ini(ini_path)
    section = f"env:{env}"
    if not ini.has_section(section):
        raise XbuildError(f"platformio.ini has no [env:{env}]")
    project = ini["platformio"]
    src_dir = ROOT / project.get("src_dir", "src")
    lib_dir = ROOT / project.get("lib_dir", "lib")
    cpu = shlex.split(_option(ini, section, "custom_cpu_flags") or "")
    if not cpu:
        raise XbuildError(f"[env:{env}] is not a cross-built env (no custom_cpu_flags)")
    build_flags = shlex.split(_option(ini, section, "build_flags") or "")
    link = shlex.split(_option(ini, section, "custom_link_flags") or "")
    ldscript = ROOT / (_option(ini, section, "board_build.ldscript") or "")
    # the source filter's +<dir/> entries under src_dir, then every library under lib_dir (PlatformIO's LDF
    # finds them through the includes; this project has one, the core)
    sources = []
    for pattern in re.findall(r"\+<([^>]+)>", _option(ini, section, "build_src_filter") or "+<*>"):
        base = src_dir / pattern.rstrip("/*")
        sources += sorted(base.rglob("*.cpp")) if base.is_dir() else [base]
    includes = []
    for lib in sorted(p for p in lib_dir.iterdir() if p.is_dir()):
        sources += sorted(lib.rglob("*.cpp"))
        includes.append(f"-I{lib}")
    # -I paths in platformio.ini are relative to the project
    build_flags = [f"-I{ROOT / f[2:]}" if f.startswith("-I") and not Path(f[2:]).is_absolute() else f
                   for f in build_flags]
    return EnvFlags(env, cpu + build_flags + includes, cpu + link, sources, ldscript)


def toolchain_missing() -> str | None:
    for tool in ("g++", "size", "objcopy"):
        if shutil.which(PREFIX + tool) is None:
            return (f"{PREFIX}{tool} not found: install Debian's gcc-arm-none-eabi and libnewlib-arm-none-eabi "
                    "(tools/setup.sh does)")
    return None


def _stale(obj: Path, dep: Path, stamp: Path, digest: str) -> bool:
    if not obj.exists() or not dep.exists() or not stamp.exists() or stamp.read_text() != digest:
        return True
    built = obj.stat().st_mtime
    deps = dep.read_text().replace("\\\n", " ").split(":", 1)[-1].split()
    return any(not Path(d).exists() or Path(d).stat().st_mtime > built for d in deps)


def build(env: str, out_dir: Path | None = None, defines: dict | None = None, jobs: int = 2,
          extra_flags: tuple[str, ...] = ()) -> Image:
    """Compile and link one env; returns the image with its section sizes. extra_flags: e.g. ("-g",) for
    line-level profiles (keep such builds apart with out_dir)."""
    missing = toolchain_missing()
    if missing:
        raise XbuildError(missing)
    flags = env_flags(env)
    extra = [f"-D{k}={v}" for k, v in (defines or {}).items()] + list(extra_flags)
    out = Path(out_dir) if out_dir else ROOT / ".pio" / "xbuild" / env
    out.mkdir(parents=True, exist_ok=True)
    compile_flags = flags.compile + extra
    digest = hashlib.sha256(" ".join(compile_flags).encode()).hexdigest()

    def compile_one(src: Path) -> tuple[Path, str | None]:
        rel = src.relative_to(ROOT)
        obj = out / "obj" / rel.with_suffix(".o")
        dep, stamp = obj.with_suffix(".d"), obj.with_suffix(".flags")
        if not _stale(obj, dep, stamp, digest):
            return obj, None
        obj.parent.mkdir(parents=True, exist_ok=True)
        cmd = [PREFIX + "g++", *compile_flags, "-MMD", "-MF", str(dep), "-c", str(src), "-o", str(obj)]
        r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
        if r.returncode != 0:
            return obj, f"{rel}:\n{r.stderr.strip()}"
        stamp.write_text(digest)
        return obj, None

    with ThreadPoolExecutor(max_workers=jobs) as pool:
        results = list(pool.map(compile_one, flags.sources))
    errors = [e for _, e in results if e]
    if errors:
        raise XbuildError(f"cross-build of {env} failed\n" + "\n".join(errors))
    elf, binary = out / "firmware.elf", out / "firmware.bin"
    cmd = [PREFIX + "g++", *flags.link, "-T", str(flags.ldscript), *[str(o) for o, _ in results],
           f"-Wl,-Map={out / 'firmware.map'}", "-o", str(elf)]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if r.returncode != 0:
        raise XbuildError(f"linking {env} failed\n{r.stderr.strip()}")
    subprocess.run([PREFIX + "objcopy", "-O", "binary", "--gap-fill", "0xff", str(elf), str(binary)], check=True)
    return Image(env, elf, binary, *sizes(elf))


def sizes(elf: Path) -> tuple[int, int, int]:
    """(text, data, bss) in bytes, as arm-none-eabi-size reports them (Berkeley format)."""
    r = subprocess.run([PREFIX + "size", "-B", str(elf)], capture_output=True, text=True, check=True)
    text, data, bss = (int(v) for v in r.stdout.splitlines()[1].split()[:3])
    return text, data, bss


def symbols(elf: Path) -> dict[str, tuple[int, int]]:
    """name -> (address, size) of the image's symbols (nm, demangled)."""
    r = subprocess.run([PREFIX + "nm", "-C", "-S", str(elf)], capture_output=True, text=True, check=True)
    out = {}
    for line in r.stdout.splitlines():
        parts = line.split(maxsplit=3)
        if len(parts) == 4:
            out[parts[3]] = (int(parts[0], 16), int(parts[1], 16))
    return out
