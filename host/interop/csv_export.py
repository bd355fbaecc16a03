"""CSV files of recordings and live telemetry, a row per tick as PlotJuggler and pandas read them; export file rules.

A recording's CSV has the recording's own columns and units (t in s, cable positions in mm, tensions in N; the
flags as 0/1, nan where the plant does not know a value). Telemetry's has time (board time in s since the first
frame: ticks at the control rate), the frame's fields in mm and N, and the raw counters. An export is written to
OUT.partial and renamed when whole, so OUT is whole or as it was; monitor --record's file grows a line per frame,
flushed and fsynced every second, so a crash cuts at most that second and a last line.
"""

from __future__ import annotations

import contextlib
import os
import time
from pathlib import Path

FLUSH_SECONDS = 1.0  # wall seconds between flushes while recording: what a crash can lose


class ExportError(Exception):
    """A file that cannot be written or read as asked (both the CSV and the MCAP files)."""


def open_new(path: Path, overwrite: bool):
    """A binary file created for writing; an existing one is replaced only with overwrite, never by accident."""
    path = Path(path)
    if path.is_dir():
        raise ExportError(f"'{path}' is a directory; give a file name")
    if not path.parent.is_dir():
        raise ExportError(f"'{path.parent}' does not exist")
    try:
        return open(path, "wb" if overwrite else "xb")
    except FileExistsError:
        raise ExportError(f"'{path}' exists; give --overwrite to replace it") from None
    except OSError as exc:
        raise ExportError(f"cannot write '{path}': {exc.strerror or exc}") from None


@contextlib.contextmanager
def whole_file(out: Path, overwrite: bool):
    """A binary stream to OUT.partial, renamed to OUT when the block ends, removed if it raises: OUT is whole or as
    it was (an old OUT stays until the new one is complete). An existing OUT is replaced only with overwrite."""
    out = Path(out)
    if out.exists() and not overwrite:
        raise ExportError(f"'{out}' exists; give --overwrite to replace it")
    partial = out.with_name(out.name + ".partial")
    stream = open_new(partial, overwrite=True)
    try:
        yield stream
        stream.close()
        os.replace(partial, out)
    except BaseException:
        stream.close()
        partial.unlink(missing_ok=True)
        raise


def export_recording_csv(rec, out: Path, overwrite: bool = False) -> int:
    """Write an opened recording's table to OUT; returns the rows. OUT is whole or, on failure, as it was."""
    import pyarrow as pa
    import pyarrow.csv as pacsv

    with whole_file(out, overwrite) as stream:
        table = rec.table()
        columns = []
        for name in table.column_names:
            column = table.column(name)
            if pa.types.is_boolean(column.type):
                column = column.cast(pa.int8())  # 0/1: a plotter's number, not the words true/false
            columns.append(column)
        table = pa.table(columns, names=table.column_names)
        stream.write((",".join(table.column_names) + "\n").encode())  # unquoted, like the rows
        pacsv.write_csv(table, stream, pacsv.WriteOptions(include_header=False, quoting_style="none"))
    return table.num_rows


TELEMETRY_COLUMNS = (["time", "tick", "mode", "faults"]
                     + [f"{name}_{i}" for name in ("command", "position") for i in (1, 2, 3)]
                     + [f"{name}_{i}" for name in ("tension", "f_int", "f_ext") for i in (1, 2, 3)]
                     + ["loop_cycles", "overruns", "bad_frames", "queued", "servo"]
                     + [f"gauge_q2_{i}" for i in (1, 2, 3)])


class TelemetryCsv:
    """Every telemetry frame a Link receives, one line each (poll() often, close() at the end): time is board time
    (ticks at the control rate since the first frame), positions in mm, tensions in N, as in a recording."""

    def __init__(self, path: Path, link, overwrite: bool = False, flush_seconds: float = FLUSH_SECONDS):
        self.path = Path(path)
        self.rate_hz = float(link.hello.control_rate_hz or 100)
        self.flush_seconds = flush_seconds
        self._queue = link.subscribe()
        self._fh = open_new(self.path, overwrite)
        self._fh.write((",".join(TELEMETRY_COLUMNS) + "\n").encode())
        self._last_flush = time.monotonic()
        self._tick0 = None
        self._ticks = 0
        self._last = None
        self.frames = 0
        self.closed = False

    def write(self, t) -> None:
        if self._tick0 is None:
            self._tick0 = self._last = t.tick
        step = (t.tick - self._last) & 0xFFFFFFFF
        self._ticks = 0 if step > 0x7FFFFFFF else self._ticks + step  # a restarted board starts again at 0
        self._last = t.tick
        values = ([f"{self._ticks / self.rate_hz:.6f}", str(t.tick), str(t.mode), str(t.faults)]
                  + [f"{v / 1e6:.6f}" for v in (*t.command_nm, *t.position_nm)]
                  + [f"{v / 1e3:.3f}" for v in (*t.tension_mN, *t.f_int_mN, *t.f_ext_mN)]
                  + [str(v) for v in (t.loop_cycles, t.overruns, t.bad_frames, t.queued, t.servo, *t.gauge_q2)])
        self._fh.write((",".join(values) + "\n").encode())
        self.frames += 1

    def poll(self) -> int:
        n = self._queue.qsize()
        for _ in range(n):
            self.write(self._queue.get())
        if time.monotonic() - self._last_flush >= self.flush_seconds:
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._last_flush = time.monotonic()
        return n

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        try:
            self.poll()
        finally:
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._fh.close()
