"""Running the STM32F405 firmware image under `qemu-system-arm -M netduinoplus2`, hardware in the loop.

QEMU's first serial port (USART1) carries the protocol on a TCP port, reached with pyserial's `socket://`. The
simulator's side (raw 20 kHz samples in, servo commands out: the same records as the native SITL's stdin/stdout,
host/firmware/sitl.py, after a start record "HIL1" + control rate) goes through two named pipes the image opens with ARM
semihosting; the image blocks on them, so it runs lock-stepped with the simulator, and when the simulator closes
them it ends QEMU (semihosting SYS_EXIT).
"""

from __future__ import annotations

import os
import shutil
import socket
import struct
import subprocess
import tempfile
import time
from pathlib import Path

QEMU = "qemu-system-arm"
HIL_MAGIC = b"HIL1"


class QemuError(RuntimeError):
    pass


def qemu_missing() -> str | None:
    if shutil.which(QEMU) is None:
        return f"{QEMU} not found: install Debian's qemu-system-arm (tools/setup.sh does)"
    return None


def default_image(cables: int = 3) -> Path:
    """The QEMU env's image for `cables` cables, cross-built (or brought up to date) now."""
    from host.firmware.pio import env_for
    from host.firmware.xbuild import build

    return build(env_for("qemu_netduinoplus2", cables)).elf


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class QemuHil:
    """One emulator running `elf`; `send`/`recv` speak to its sensor/servo port, `port` is its protocol port."""

    def __init__(self, elf: str | Path | None, rate_hz: int, protocol_port: int | None = None, icount: bool = False):
        missing = qemu_missing()
        if missing:
            raise QemuError(missing)
        elf = Path(elf) if elf is not None else default_image()
        if not elf.exists():
            raise QemuError(f"no firmware image at {elf}")
        self._dir = tempfile.TemporaryDirectory(prefix="tc-qemu-")
        work = Path(self._dir.name)
        for name in ("hil.in", "hil.out"):
            os.mkfifo(work / name)
        self.tcp_port = protocol_port or free_tcp_port()
        self.port = f"socket://127.0.0.1:{self.tcp_port}"
        args = [QEMU, "-M", "netduinoplus2", "-display", "none", "-monitor", "none", "-kernel", str(elf.resolve()),
                "-serial", f"tcp:127.0.0.1:{self.tcp_port},server=on,wait=off",
                "-semihosting-config", "enable=on,target=native"]
        if os.environ.get("TC_QEMU_DEBUG"):
            args += ["-d", os.environ.get("TC_QEMU_DEBUG_FLAGS", "unimp,guest_errors"), "-D", os.environ["TC_QEMU_DEBUG"]]
        if icount:
            args += ["-icount", "shift=0"]
        # the image opens the pipes relative to QEMU's working directory
        self.proc = subprocess.Popen(args, cwd=work, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                     stderr=subprocess.PIPE)
        self._tx = self._open_fifo(work / "hil.in", os.O_WRONLY)
        # the image opens its reply pipe right after its input pipe: a blocking open returns as soon as it has
        self._rx = open(work / "hil.out", "rb", buffering=0)
        self.send(HIL_MAGIC + struct.pack("<I", rate_hz))

    def _open_fifo(self, path: Path, flags: int, timeout: float = 20.0):
        """Open our writing end once the image has opened its reading end, or fail when it never does."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                fd = os.open(path, flags | os.O_NONBLOCK)
                os.set_blocking(fd, True)
                return os.fdopen(fd, "wb", buffering=0)
            except OSError:  # ENXIO: no reader yet on a FIFO opened for writing
                pass
            if self.proc.poll() is not None:
                raise QemuError(f"{QEMU} exited: {self.error_text() or 'no message'}")
            if time.monotonic() > deadline:
                self.close()
                raise QemuError(f"the firmware image did not open its HIL channel within {timeout:.0f} s")
            time.sleep(0.01)

    def send(self, data: bytes) -> None:
        self._tx.write(data)

    def recv(self, n: int) -> bytes:
        out = b""
        while len(out) < n:
            chunk = self._rx.read(n - len(out))
            if not chunk:
                break
            out += chunk
        return out

    def error_text(self) -> str:
        if self.proc.poll() is None:
            return ""
        return (self.proc.stderr.read() or b"").decode(errors="replace").strip()

    def close(self) -> None:
        for f in (getattr(self, "_tx", None), getattr(self, "_rx", None)):
            try:
                if f is not None:
                    f.close()
            except OSError:
                pass
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._dir.cleanup()
