"""Recordings survive crashes: whole parts, a journal that loses at most a robot second, and readable leftovers."""

import json
import multiprocessing
import os
import signal

import numpy as np
import pyarrow.parquet as pq
import pytest

from host.data.summary import split_blocks
from host.data.recording import (FORMAT, JOURNAL, SCHEMA, RecordingError, RecordingWriter, open_recording,
                            prepare_directory, read_journal, seal_journal)

RATE = 100.0


def rows(t0, n):
    t = t0 + np.arange(n) / RATE
    cols = {name: np.zeros(n) for name in SCHEMA.names}
    cols.update(t=t, run=np.zeros(n, np.int16), segment=np.zeros(n, np.int32),
                sleeping=np.zeros(n, bool), band_violation=np.zeros(n, bool))
    cols["tension_1"] = np.sin(t)
    return cols


def make(root, **kw):
    prepare_directory(root, resume=False, overwrite=False)
    w = RecordingWriter(root, RATE, **kw)
    w.write_meta({"format": FORMAT, "rate_hz": RATE, "band": [5, 40], "runs": [{"run": 0}], "seed": 0})
    return w


def write_then_die(root, n_rows, chunk):
    # a real-time robot: every robot second is flushed as soon as it is buffered (flush_wall=0)
    w = make(root, part_seconds=30.0, flush_wall=0.0)
    done = 0
    while done < n_rows:
        k = min(chunk, n_rows - done)
        w.append(rows(done / RATE, k))
        done += k
    os.kill(os.getpid(), signal.SIGKILL)


@pytest.mark.parametrize("n_rows", [4567, 3000, 6099])
def test_sigkill_loses_at_most_the_last_second(tmp_path, n_rows):
    root = tmp_path / "rec"
    proc = multiprocessing.get_context("fork").Process(target=write_then_die, args=(root, n_rows, 25))
    proc.start()
    proc.join()
    assert proc.exitcode == -signal.SIGKILL
    rec = open_recording(root)
    t = rec.columns("t")["t"]
    assert n_rows - RATE <= len(t) <= n_rows  # at most one robot second lost
    np.testing.assert_allclose(t, np.arange(len(t)) / RATE)
    for part in rec.parts:  # every finished part is whole
        assert pq.read_metadata(part).num_rows == 3000
    assert len(rec.parts) == len(t) // 3000


def test_cut_off_journal_keeps_its_whole_batches(tmp_path):
    root = tmp_path / "rec"
    w = make(root, flush_wall=0.0)
    for start, n in ((0, 100), (100, 100), (200, 50)):  # three batches: a second, a second, half a second
        w.append(rows(start / RATE, n))
    w.flush()
    w._sink.flush()
    size = (root / JOURNAL).stat().st_size
    with open(root / JOURNAL, "r+b") as fh:  # a crash in the middle of writing the last batch
        fh.truncate(size - 40)
    table, clean = read_journal(root / JOURNAL)
    assert not clean and table.num_rows == 200
    rec = open_recording(root)
    assert any("cut-off" in d for d in rec.damage)
    assert seal_journal(root) == 200
    assert not (root / JOURNAL).exists() and len(open_recording(root).parts) == 1


def test_close_turns_the_journal_into_parts(tmp_path):
    root = tmp_path / "rec"
    w = make(root, part_seconds=10.0)
    for k in range(0, 2500, 100):
        w.append(rows(k / RATE, 100))
    w.close()
    rec = open_recording(root)
    assert [pq.read_metadata(p).num_rows for p in rec.parts] == [1000, 1000, 500]
    assert not (root / JOURNAL).exists()
    assert rec.table().num_rows == 2500 and rec.damage == []


def test_existing_data_is_not_overwritten_by_accident(tmp_path):
    root = tmp_path / "rec"
    make(root).close()
    with pytest.raises(RecordingError, match="--resume"):
        prepare_directory(root, resume=False, overwrite=False)
    other = tmp_path / "photos"
    other.mkdir()
    (other / "cat.jpg").write_text("x")
    with pytest.raises(RecordingError, match="refusing"):
        prepare_directory(other, resume=False, overwrite=True)
    assert (other / "cat.jpg").exists()
    with pytest.raises(RecordingError, match="nothing to resume"):
        prepare_directory(other, resume=True, overwrite=False)


def test_unreadable_part_is_reported(tmp_path):
    root = tmp_path / "rec"
    w = make(root, part_seconds=5.0)
    w.append(rows(0, 1000))
    w.close()
    first = open_recording(root).parts[0]
    first.write_bytes(b"not parquet at all")
    rec = open_recording(root)
    assert any(first.name in d for d in rec.damage)
    assert rec.table().num_rows == 500  # the other part still reads


def test_meta_is_json_and_logs_skip_torn_lines(tmp_path):
    root = tmp_path / "rec"
    w = make(root)
    w.log_segment({"segment": 0, "velocity": 1.0})
    with open(root / "segments.jsonl", "a") as fh:
        fh.write('{"segment": 1, "veloc')  # torn by a crash
    assert open_recording(root).segments == [{"segment": 0, "velocity": 1.0}]
    assert json.loads((root / "meta.json").read_text())["format"] == FORMAT


def test_split_is_contiguous_80_20_with_a_gap():
    s = split_blocks(1000, 0.8, blocks=1, gap=50)
    assert s.train == [(0, 750)] and s.validation == [(800, 1000)]
    s = split_blocks(1000, 0.8, blocks=2)
    assert s.train == [(0, 400), (500, 900)] and s.validation == [(400, 500), (900, 1000)]
    covered = sum(b - a for a, b in s.train + s.validation)
    assert covered == 1000


def test_split_never_crosses_a_run_boundary():
    runs = np.repeat([0, 1], [300, 700])
    s = split_blocks(1000, 0.8, run_ids=runs)
    for a, b in s.train + s.validation:
        assert len(set(runs[a:b])) == 1
    assert (0, 300) in s.train and (300, 800) in s.train


def test_overwrite_keeps_the_old_recording_until_the_new_one_has_started(tmp_path):
    from host.data.collect import TensionBand, collect

    root = tmp_path / "rec"
    w = make(root)
    w.append(rows(0, 500))
    w.close()
    before = sorted(p.name for p in root.iterdir())

    def unreachable(seed, run):  # a board that is not there: the new recording never starts
        raise RecordingError("no answer from firmware on /dev/ttyACM0 at 921600 baud")

    with pytest.raises(RecordingError, match="no answer"):
        collect(root, unreachable, 10.0, TensionBand(5.0, 40.0), overwrite=True, progress=False)
    assert sorted(p.name for p in root.iterdir()) == before  # the old recording is back, whole
    assert not (tmp_path / "rec.replaced").exists()
    assert open_recording(root).table().num_rows > 0

    from host.sim import SimulatedRobot, load_config

    cfg = load_config()
    collect(root, lambda seed, run: SimulatedRobot(cfg, seed=seed), 20.0, TensionBand(5.0, 40.0), overwrite=True,
            progress=False)
    assert open_recording(root).meta["format"] and not (tmp_path / "rec.replaced").exists()  # replaced, aside gone
