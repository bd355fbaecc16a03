"""A recording with a damaged Parquet part: `host data info` names it, and training skips it with a warning
without streaming across the hole it leaves."""

from __future__ import annotations

import numpy as np

from host.cli import main
from host.data.recording import open_recording
from host.learn.train import load_dataset


def test_a_corrupted_part_is_reported_and_training_skips_it(tmp_path, capsys):
    rec_dir = tmp_path / "rec"
    assert main(["collect", "--out", str(rec_dir), "--minutes", "25", "--quiet"]) == 0
    parts = sorted(rec_dir.glob("part-*.parquet"))
    assert len(parts) >= 3
    whole = load_dataset(rec_dir)
    victim = parts[1]
    data = bytearray(victim.read_bytes())
    data[len(data) // 2: len(data) // 2 + 64] = b"\xAA" * 64  # a scrambled stretch in the middle of the file
    data[-8:] = b"\x00" * 8  # and a broken footer, so no reader can open it
    victim.write_bytes(bytes(data))
    capsys.readouterr()

    assert main(["data", "info", str(rec_dir)]) == 0
    out = capsys.readouterr().out
    assert f"{victim.name} is unreadable" in out

    damaged = load_dataset(rec_dir)
    part_rows = len(whole.commands) - len(damaged.commands)
    assert part_rows > 0 and any(victim.name in w for w in damaged.warnings)
    # the rows on both sides of the hole are separate stretches: no training or validation range spans it
    t = open_recording(rec_dir).table().column("t").to_numpy()
    hole = int(np.flatnonzero(np.diff(t) > 0.015)[0]) + 1
    for a, b in damaged.train + damaged.validation:
        assert not (a < hole < b)
    assert main(["train", "--data", str(rec_dir), "--out", str(tmp_path / "m"), "--epochs", "1", "--quiet",
                 "--threads", "1"]) == 0
    err = capsys.readouterr().err
    assert err.count("host: warning:") == 1 and victim.name in err


def test_a_recording_with_no_readable_part_is_called_damaged_not_empty(tmp_path, capsys):
    rec_dir = tmp_path / "rec"
    assert main(["collect", "--out", str(rec_dir), "--minutes", "1", "--quiet"]) == 0
    for part in rec_dir.glob("part-*.parquet"):
        part.write_bytes(b"\x00" * 64)  # nothing any reader can open
    capsys.readouterr()
    csv = tmp_path / "out" / "rec.csv"
    assert main(["data", "export", str(rec_dir), "--csv", str(csv)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is damaged: none of its" in err[0] and "can be read" in err[0], err
    assert not csv.exists() and not csv.parent.exists()  # no header-only file that says 'empty'
    assert main(["train", "--data", str(rec_dir), "--out", str(tmp_path / "m"), "--epochs", "1", "--quiet"]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert len(err) == 1 and "is damaged" in err[0] and "empty" not in err[0], err
