"""The documentation site builds: `mkdocs build --strict` fails on any warning (a broken link or anchor, a page missing
from the navigation), and docs/protocol.md is exactly what host/firmware/codegen.py makes from messages.toml."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from host.firmware import codegen

ROOT = Path(__file__).resolve().parents[1]


def test_protocol_page_is_generated_from_the_schema():
    page = ROOT / "docs" / "protocol.md"
    assert page.read_text() == codegen.protocol_docs(), "docs/protocol.md is stale: run python -m host.firmware.codegen"
    assert codegen.files()[page] == codegen.protocol_docs()  # and the generator writes it with the code


def test_protocol_page_names_every_field_with_its_unit():
    from host.protocol import schema as ps

    page = codegen.protocol_docs()
    for m in ps.load().messages:
        assert f"### {m.name}\n" in page
        for f in m.fields:
            assert f.doc, f"{m.name}.{f.name} has no doc in messages.toml"
            assert any(line.startswith(f"| `{f.name}` |") and (f.unit or "—") in line for line in page.splitlines())


def build(tmp_path: Path, config: Path) -> subprocess.CompletedProcess:
    pytest.importorskip("mkdocs")
    pytest.importorskip("material")
    return subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file", str(config),
                           "--site-dir", str(tmp_path / "site")], capture_output=True, text=True, cwd=ROOT,
                          env={**os.environ, "NO_MKDOCS_2_WARNING": "1"}, timeout=300)


def test_mkdocs_build_strict_passes(tmp_path):
    r = build(tmp_path, ROOT / "mkdocs.yml")
    assert r.returncode == 0, r.stdout + r.stderr
    assert (tmp_path / "site" / "protocol" / "index.html").exists()
    assert (tmp_path / "site" / "hardware" / "index.html").exists()


def test_mkdocs_strict_fails_on_a_broken_link(tmp_path):
    docs = tmp_path / "docs"
    docs.mkdir()
    (docs / "index.md").write_text("# Broken\n\nA link to [nowhere](missing.md).\n")
    config = tmp_path / "mkdocs.yml"
    config.write_text((ROOT / "mkdocs.yml").read_text().split("\nnav:", 1)[0].replace("docs_dir: docs",
                                                                                        f"docs_dir: {docs}"))
    r = build(tmp_path, config)
    assert r.returncode != 0 and "missing.md" in r.stdout + r.stderr


@pytest.mark.parametrize("figure, first_column", [("evaluate-suite", "scenario"),
                                                   ("two-segment-suite", "scenario (two segments)")])
def test_the_suite_table_quotes_one_statistic_the_committed_numbers_give(figure, first_column):
    """docs/evaluation.md's suite tables: every max |error| cell is the median [min-max] over seeds of each seed's
    worst tick, as docs/figures/FIGURE.json holds it (issue 23: it once mixed the worst seed with medians), and every
    ratio cell is that JSON's median ratio to the validation MAE."""
    import json
    import re

    numbers = json.loads((ROOT / "docs" / "figures" / f"{figure}.json").read_text())["scenarios"]
    text = (ROOT / "docs" / "evaluation.md").read_text()
    header = next(line for line in text.splitlines() if line.startswith(f"| {first_column} | scored (s) | MAE (N) | max"))
    assert "each seed's worst tick" in header
    rows = text.split(header, 1)[1].splitlines()[2:2 + len(numbers)]
    assert len(rows) == len(numbers)
    for row, (name, s) in zip(rows, numbers.items()):
        cell = row.split(" | ")[3]
        m = s["max_abs_N"]
        want = f"{m['median']:.1f} [{m['min']:.1f}–{m['max']:.1f}]"
        assert re.match(re.escape(want), cell), (name, cell, want)
        ratio = row.split(" | ")[4]
        assert ratio.startswith(f"**{s['ratio_to_validation']['median']:.2f}**"), (name, ratio)


def test_the_two_segment_experiments_table_quotes_the_committed_runs():
    """docs/experiments.md's two-segment insertion row: the S-tube's times above 6/7/8 N, both runs, as the committed
    JSON's means over seeds give them, and every insertion through the tube."""
    import json

    result = json.loads((ROOT / "docs" / "figures" / "experiments-two-segment" / "insertion-100hz.json").read_text())
    figures = result["figures"]
    text = (ROOT / "docs" / "experiments.md").read_text().split("## Two segments", 1)[1]
    row = next(line for line in text.splitlines() if line.startswith("| insertion into an S-shaped tube"))
    cells = row.split(" | ")
    for cell, run in ((cells[1], "compliant"), (cells[2], "controller off")):
        want = "/".join(f"{figures[run]['seconds_above_N'][th]['mean']:.2f}" for th in ("6", "7", "8"))
        assert cell.startswith(want), (run, cell, want)
    assert result["options"]["tube"]["second_bend_angle"] > 0  # an S
    through = [seed["runs"][run]["insertions_through_tube"] for seed in result["per_seed"] for run in seed["runs"]]
    assert through == [10] * len(through)


@pytest.mark.parametrize("figure", ["compare.json", "compare-two-segment.json"])
def test_table_i_on_the_training_page_is_its_committed_json(figure):
    """host compare's own table of the committed rows, row for row, on docs/training.md: the page cannot quote
    numbers its figure does not hold."""
    import json

    from host.learn.compare import markdown_table

    result = json.loads((ROOT / "docs" / "figures" / figure).read_text())
    page = (ROOT / "docs" / "training.md").read_text()
    for line in markdown_table(result).splitlines()[2:]:
        label, seq, *numbers = [cell.strip() for cell in line.strip("|").split("|")]
        row = next((r for r in page.splitlines() if r.startswith(f"| {label} | {seq} |")
                    and [c.strip() for c in r.strip("|").split("|")][2:6] == numbers[:4]), None)
        assert row is not None, f"docs/training.md lacks {figure}'s row {line}"
