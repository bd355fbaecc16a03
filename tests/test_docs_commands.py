"""Every `host …` command the README and the docs pages give (the robot owner's guide among them) parses with today's CLI."""

import re
import shlex
from pathlib import Path

import pytest

from host.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
# pages that are mostly commands: too few found there means the extraction broke
MANY = {"README.md": 10, "hardware.md": 10, "application.md": 8, "stm32.md": 5}


def host_commands(text: str) -> list[str]:
    """`host …` lines of sh blocks, and inline spans that are whole examples (they name a device), comments cut and
    placeholders filled; inline spans that only name a command are left alone."""
    lines = []
    for block in re.findall(r"```(?:sh|bash)\n(.*?)```", text, flags=re.S):
        lines += [ln.split(" #")[0].strip() for ln in block.splitlines()]
    lines += [span for span in re.findall(r"`(host [^`\n]+)`", text) if "/dev/" in span]
    return [ln.replace("A,B,C", "14,14.5,13.8") for ln in lines if ln.startswith("host ") and "…" not in ln]


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_documented_commands_parse(doc):
    commands = host_commands(doc.read_text())
    assert len(commands) >= MANY.get(doc.name, 0), f"{doc.name}: too few host commands found, the extraction is broken"
    parser = build_parser()
    bad = []
    for line in commands:
        try:
            parser.parse_args(shlex.split(line)[1:])
        except SystemExit:
            bad.append(line)
    assert not bad, f"{doc.name}: these commands do not parse: {bad}"


def test_the_readme_links_the_guide_and_gives_its_short_path():
    readme = (ROOT / "README.md").read_text()
    assert "(docs/hardware.md)" in readme
    section = readme.split("## On a real robot", 1)[1].split("\n## ", 1)[0]
    steps = re.findall(r"^(\d+)\. ", section, flags=re.M)
    assert steps == [str(i) for i in range(1, len(steps) + 1)] and len(steps) >= 8


def test_the_readme_flashing_step_names_the_offline_build():
    """Without PlatformIO's registry `pio run -e nucleo_f446re` fails after a minute: step 2 says what to do instead."""
    section = (ROOT / "README.md").read_text().split("## On a real robot", 1)[1].split("\n## ", 1)[0]
    step2 = re.search(r"^2\. (.*?)(?=^3\. )", section, flags=re.M | re.S).group(1)
    assert "pio run -e nucleo_f446re" in step2 and "host xbuild --env nucleo_f446re" in step2
    build_parser().parse_args(["xbuild", "--env", "nucleo_f446re"])
