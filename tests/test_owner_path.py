"""The README's path for a robot owner, walked in order on one persistent simulated board, then the board rebooted.

Steps 3-9 of "On a real robot" are taken from the README itself, so the test walks what the page says, with three
changes a test needs: the device becomes the pty of a `host sitl --flash FILE` board (one board for every step, its
flash a file, as a real board keeps its flash), the 2 h collection becomes 10 minutes of robot time, and training
runs one epoch. The loads of the gauge calibration are typed on standard input, as a person would.
"""

import io
import re
import shlex
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from host.protocol import messages as pm
from host.protocol.commands import set_mode, wait_at_home
from host.protocol.link import Link

ROOT = Path(__file__).resolve().parents[1]
HOME = (14.0, 14.5, 13.8)


def readme_steps() -> dict[int, list[str]]:
    """The `host …` commands of each numbered step of the README's "On a real robot"."""
    section = (ROOT / "README.md").read_text().split("## On a real robot", 1)[1].split("\n## ", 1)[0]
    steps = {}
    # a step runs to the next step or the first blank line (the list's end)
    for number, text in re.findall(r"^(\d+)\. (.*?)(?=^\d+\. |\n\s*\n|\Z)", section, flags=re.M | re.S):
        steps[int(number)] = re.findall(r"`(host [^`]+)`", text)
    return steps


def _walkable(command: str, port: str) -> list[str]:
    """The README's command as this test runs it (see the module docstring)."""
    words = shlex.split(command.replace("/dev/ttyACM0", port).replace("A,B,C", ",".join(map(str, HOME))))[1:]
    if words[0] == "collect" and "--hours" in words:
        at = words.index("--hours")
        words[at:at + 2] = ["--minutes", "10"]
    if words[0] == "train":
        words += ["--epochs", "1", "--threads", "1"]
    return words


class Board:
    """`host sitl --flash FILE` in its own process: the simulated board, its pty, and its flash kept in the file."""

    def __init__(self, flash: Path):
        self.proc = subprocess.Popen([sys.executable, "-m", "host", "sitl", "--flash", str(flash)],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        first = self.proc.stdout.readline()
        match = re.search(r" on (\S+) \(", first)
        assert match, f"host sitl said {first!r}; {self.proc.stderr.read() if self.proc.poll() is not None else ''}"
        self.port = match.group(1)
        self.said = [first.strip(), self.proc.stdout.readline().strip()]

    def stop(self) -> None:
        self.proc.send_signal(signal.SIGINT)  # Ctrl-C: the board's flash is written back to the file
        assert self.proc.wait(timeout=60) == 0, self.proc.stderr.read()


@pytest.fixture
def walk(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the README's relative paths (rec, models/, out/) land here
    board = Board(tmp_path / "board.bin")
    yield tmp_path, board
    if board.proc.poll() is None:
        board.proc.kill()
        board.proc.wait()


def test_the_readme_steps_3_to_9_on_one_board_and_it_boots_compliant(walk, monkeypatch, capsys):
    from host.cli import main
    from host.fixedpoint import blob as wb

    tmp_path, board = walk
    assert "uncalibrated" in board.said[1]  # a new flash: a new board
    steps = readme_steps()
    assert sorted(steps) == list(range(1, 10)), "the README's path has changed: update this test"
    for number in range(3, 10):
        assert steps[number], f"README step {number} gives no host command"
        for command in steps[number]:
            words = _walkable(command, board.port)
            if words[:2] == ["calibrate", "gauges"]:  # the loads the person hangs, typed when asked
                monkeypatch.setattr(sys, "stdin", io.StringIO("0N\n1kg\n2kg\n\n" * 3))
            code = main(words)
            out = capsys.readouterr()
            assert code == 0, f"README step {number}: host {' '.join(words)} failed: {out.err.strip()}"
    blob = (tmp_path / "out" / "weights" / "weights.bin").read_bytes()
    with Link(board.port) as link:
        before = link.handshake()
    assert before.mode == pm.Mode.COMPLIANT and before.gauges_set

    board.stop()  # power off; the flash file is the board's flash
    board = Board(tmp_path / "board.bin")
    try:
        assert "stored in its flash" in board.said[1] or "as its flash holds" in board.said[1]
        with Link(board.port) as link:
            hello = link.handshake()
            telemetry = link.wait_telemetry(20, timeout=30)
            # the stored home is idle's pose (compliant has been moving the cables since power-on: a model of one
            # epoch on 10 minutes of data errs beyond its deadband)
            set_mode(link, "idle")
            wait_at_home(link, HOME, 20.0)
            parked = link.wait_telemetry(1, timeout=30)[-1]
    finally:
        board.stop()
    assert hello.mode == pm.Mode.COMPLIANT  # step 9's --boot --save: compliant at power-up, no PC
    assert bytes(hello.model_id) == wb.check(blob).model_id  # step 8's upload, not the compiled-in model
    assert hello.gauges_set and tuple(hello.gauge_gain_q16) == tuple(before.gauge_gain_q16)  # step 4's calibration
    assert tuple(hello.gauge_offset_q16) == tuple(before.gauge_offset_q16)
    assert all(t.mode == pm.Mode.COMPLIANT and t.servo == pm.Servo.ON for t in telemetry)
    np.testing.assert_allclose(np.asarray(parked.command_nm) / 1e6, HOME, atol=1e-6)  # step 3's stored home


def test_the_walk_reads_every_step_the_readme_gives():
    steps = readme_steps()
    assert any(c.startswith("host collect") and "--hours" in c for c in steps[6])
    assert any("--boot --save" in c for c in steps[9]) and not any("host sitl" in c for c in steps[9])
    assert _walkable("host collect --port /dev/ttyACM0 --out rec --hours 2 --home A,B,C", "/dev/pts/9") == \
        ["collect", "--port", "/dev/pts/9", "--out", "rec", "--minutes", "10", "--home", "14.0,14.5,13.8"]
