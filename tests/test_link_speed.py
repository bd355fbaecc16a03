"""One link speed: messages.toml's link_baud is the firmware's UART rate, the host's default and monitor_speed, and
every --port command takes --baud; a handshake that gets no answer names the port and the rate it tried."""

from __future__ import annotations

import argparse
import inspect
import os
import subprocess

import pytest

from host.protocol import messages as pm
from host.protocol import schema as protocol_schema
from host.cli import build_parser, main
from host.firmware.pio import ROOT
from host.protocol.link import Link, LinkError
from host.firmware.xbuild import BOARD_ENVS, PREFIX, STM32_ENVS, _get, env_flags, project_config

BAUD = protocol_schema.load().link_baud


def test_the_schema_rate_is_the_hosts_default_and_platformios_monitor_speed():
    assert pm.LINK_BAUD == BAUD  # the generated module (its staleness is tests/test_fixedpoint.py's)
    assert inspect.signature(Link.__init__).parameters["baudrate"].default == BAUD
    config = project_config(ROOT / "platformio.ini")
    for env in BOARD_ENVS:
        assert _get(config, f"env:{env}", "monitor_speed") == BAUD, env


@pytest.mark.parametrize("env", STM32_ENVS)
def test_each_board_image_runs_its_uart_at_the_schema_rate(env, tmp_path):
    # compiled with the image's own flags, so the board_config.h each board builds with is the one checked
    flags = env_flags(env)
    probe = tmp_path / "baud.cpp"
    probe.write_text('#include "board_config.h"\n'
                     f"static_assert(board::kBaud == {BAUD}u, \"the UART runs at another rate than link_baud\");\n")
    r = subprocess.run([PREFIX + "g++", *flags.compile, f"-I{ROOT / 'firmware' / 'src' / 'stm32'}", "-fsyntax-only",
                        str(probe)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def _parsers(parser: argparse.ArgumentParser, path=()):
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _parsers(sub, path + (name,))


def test_every_port_command_takes_baud_with_the_schema_default():
    with_port = 0
    for path, parser in _parsers(build_parser()):
        options = {s: a for a in parser._actions for s in a.option_strings}
        if "--port" in options:
            with_port += 1
            assert "--baud" in options, f"host {' '.join(path)} has --port but no --baud"
            assert options["--baud"].default == BAUD, path
    assert with_port >= 4  # collect, upload-weights, run, monitor at least


@pytest.fixture
def silent_port():
    """A pty nobody answers on: a serial device whose line settings the host can set and read back."""
    master, slave = os.openpty()
    yield os.ttyname(slave)
    os.close(slave)
    os.close(master)


def test_a_port_opens_at_the_schema_rate_unless_told_otherwise(silent_port):
    with Link(silent_port) as link:
        assert link.port.baudrate == BAUD
    with Link(silent_port, baudrate=115200) as link:
        assert link.port.baudrate == 115200


def test_a_handshake_without_an_answer_names_the_port_and_rate(silent_port):
    with Link(silent_port, baudrate=115200, timeout=0.05, retries=2) as link:
        with pytest.raises(LinkError) as err:
            link.handshake()
    text = str(err.value)
    assert "\n" not in text and silent_port in text and "115200 baud" in text and f"{BAUD} baud" in text


def test_the_cli_reports_the_silent_port_and_rate_in_one_line(silent_port, capsys):
    assert main(["monitor", "--port", silent_port, "--baud", "230400", "--seconds", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and silent_port in err[0] and "230400 baud" in err[0]


def test_a_bad_baud_is_one_line(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["monitor", "--port", "sitl", "--baud", "fast"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "--baud" in err[-1] and "must be a whole number" in err[-1]
