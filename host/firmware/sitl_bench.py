"""The calibration bench of a `host sitl` board: unhooking its simulated cables from another process.

On a real robot, `host tare` and `host calibrate gauges` ask a person to unhook the cables and hang known loads. A
board run by `host sitl` lives in its own process, so the host command that calibrates it cannot reach its robot.
This is the side channel between them: `host sitl` serves it on a Unix socket named after its pty, and the tare
and calibrate commands find it by the port they were given and hang the loads themselves, as they do on their
private `--port sitl`. Nothing of it is in the serial protocol: a real board has no such thing.

The socket speaks one JSON object per line: {"loads_N": [x or null, ...]} sets what each gauge carries (null: the
cable is back on the robot) and is answered {"ok": true}; anything else is answered {"error": "..."}.
"""

from __future__ import annotations

import json
import math
import os
import socket
import tempfile
import threading
from pathlib import Path

import numpy as np


class BenchError(RuntimeError):
    pass


def socket_path(port: str) -> Path:
    """Where the bench of the board on `port` listens (the pty's name made a file name, in the temp folder)."""
    name = "".join(c if c.isalnum() else "_" for c in str(port).strip("/"))
    return Path(tempfile.gettempdir()) / f"tendon-sitl-bench-{name}.sock"


class BenchServer:
    """Serves the bench of one SITL board (its GaugeRig's loads_N) until closed; a thread per client."""

    def __init__(self, port: str, loads_N: np.ndarray):
        self.path = socket_path(port)
        self.loads = loads_N
        self._lock = threading.Lock()
        if self.path.exists():  # a bench left by a board that is gone: its pty name is ours now
            self.path.unlink()
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._sock.bind(str(self.path))
        self._sock.listen(4)
        self._closed = False
        threading.Thread(target=self._serve, name="sitl-bench", daemon=True).start()

    def _serve(self) -> None:
        while not self._closed:
            try:
                conn, _ = self._sock.accept()
            except OSError:
                return
            threading.Thread(target=self._client, args=(conn,), daemon=True).start()

    def _client(self, conn: socket.socket) -> None:
        with conn, conn.makefile("rw") as stream:
            for line in stream:
                stream.write(json.dumps(self._answer(line)) + "\n")
                stream.flush()

    def _answer(self, line: str) -> dict:
        try:
            loads = json.loads(line)["loads_N"]
            values = [math.nan if v is None else float(v) for v in loads]
        except (ValueError, KeyError, TypeError):
            return {"error": "expected {\"loads_N\": [x or null, ...]}"}
        if len(values) != len(self.loads) or any(not math.isnan(v) and not math.isfinite(v) for v in values):
            return {"error": f"loads_N needs {len(self.loads)} finite numbers or nulls"}
        with self._lock:
            self.loads[:] = values
        return {"ok": True}

    def close(self) -> None:
        self._closed = True
        self._sock.close()
        try:
            os.unlink(self.path)
        except OSError:
            pass


class BenchClient:
    """The host command's end: sets the loads on the gauges of the `host sitl` board on `port`."""

    def __init__(self, port: str):
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            self._sock.connect(str(socket_path(port)))
        except OSError as exc:
            self._sock.close()
            raise BenchError(f"no simulated bench for {port}: {exc.strerror or exc}") from None
        self._stream = self._sock.makefile("rw")

    @staticmethod
    def available(port: str) -> bool:
        """Whether a `host sitl` board on `port` serves a bench (its socket exists)."""
        return socket_path(port).exists()

    def set_loads(self, loads_N) -> None:
        self._stream.write(json.dumps({"loads_N": [None if math.isnan(v) else float(v) for v in loads_N]}) + "\n")
        self._stream.flush()
        answer = json.loads(self._stream.readline() or '{"error": "the bench closed"}')
        if "error" in answer:
            raise BenchError(f"the simulated bench refused: {answer['error']}")

    def close(self) -> None:
        self._stream.close()
        self._sock.close()
