#!/usr/bin/env bash
# Installs everything `make demo` and `make test` need: Debian packages when missing, then .venv with pinned torch
# (TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu for its CPU build off the project machines) and .[dev].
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
command -v chromium >/dev/null || need_apt+=(chromium)  # the live view's screenshot test (Playwright drives it)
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
# torch is pinned to one release, 2.13.0; the pin does not choose the build (CPU or CUDA), the index does. On the
# project machines pip's configured find-links hold the CPU wheel of 2.13.0, so the pin resolves to it. Elsewhere
# PyPI's Linux wheel of 2.13.0 is the CUDA build (several GB with its nvidia-* wheels), which a GPU machine may want;
# TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu takes the CPU build from PyTorch's own index instead.
TORCH_PIN="torch==2.13.0"
if [ -n "${TORCH_INDEX_URL:-}" ]; then
    .venv/bin/python -m pip install -q "$TORCH_PIN" --index-url "$TORCH_INDEX_URL"
else
    .venv/bin/python -m pip install -q "$TORCH_PIN"
fi
# dev = every extra (train, firmware, docs) and the test tools: all that `make demo` and `make test` run
.venv/bin/python -m pip install -q -e ".[dev]"
# PlatformIO's registry may be unreachable (it is on the project machines): seed what `pio run -e native` needs.
.venv/bin/python tools/pio_offline.py
touch .venv/.installed
