#!/usr/bin/env bash
# Installs everything `make demo` and `make test` need: Debian packages when missing, then .venv with pinned torch.
set -euo pipefail
cd "$(dirname "$0")/.."

# Debian packages this project needs; installed only when a command is missing (we run as root on the project machines).
need_apt=()
command -v python3 >/dev/null || need_apt+=(python3)
python3 -c "import venv, ensurepip" 2>/dev/null || need_apt+=(python3-venv)
command -v gcc >/dev/null || need_apt+=(gcc)  # Numba needs none, but sdists among the dependencies may
command -v g++ >/dev/null || need_apt+=(g++)  # the native firmware build
command -v arm-none-eabi-g++ >/dev/null || need_apt+=(gcc-arm-none-eabi)  # the STM32 images (host xbuild)
[ -e /usr/lib/arm-none-eabi/newlib/libc_nano.a ] || [ -e /usr/lib/arm-none-eabi/lib/libc_nano.a ] \
    || need_apt+=(libnewlib-arm-none-eabi)
command -v qemu-system-arm >/dev/null || need_apt+=(qemu-system-arm)  # the STM32F405 image under emulation
command -v clang++ >/dev/null || need_apt+=(clang)  # libFuzzer with ASan/UBSan for `host fuzz`
if [ ${#need_apt[@]} -gt 0 ]; then
    SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need_apt[@]}"
fi

PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ] || ! .venv/bin/python -c "" 2>/dev/null; then
    "$PY" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip
# Exact pin: a loose torch requirement resolves to a multi-GB CUDA build; 2.13.0 is the CPU wheel.
.venv/bin/python -m pip install -q "torch==2.13.0"
.venv/bin/python -m pip install -q -e ".[dev]"
# PlatformIO's registry may be unreachable (it is on the project machines): seed what `pio run -e native` needs.
.venv/bin/python tools/pio_offline.py
touch .venv/.installed
