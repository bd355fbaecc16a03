"""The README and the docs pages hold together: the plant-interface example runs as written on its page, the README
names the Makefile's two targets and stays short, and every relative link in the README and the pages resolves."""

import re
from pathlib import Path
from urllib.parse import unquote

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"
PLANT_PAGE = DOCS / "plant.md"


def python_blocks(path: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", path.read_text(), flags=re.S)


def test_plant_page_example_runs(capsys):
    blocks = [b for b in python_blocks(PLANT_PAGE) if "class SpringPlant(Plant)" in b]
    assert len(blocks) == 1
    namespace: dict = {}
    exec(compile(blocks[0], str(PLANT_PAGE), "exec"), namespace)
    metrics = namespace["metrics"]
    assert metrics["speeds"]["1"]["hysteresis_offset_N"] == 0.0
    assert abs(metrics["speeds"]["1"]["rise_slope_N_per_mm"] - 4.0) < 1e-9
    assert capsys.readouterr().out.strip() == "0.0"


def make_targets() -> set[str]:
    return set(re.findall(r"^([a-z][\w-]*):", (ROOT / "Makefile").read_text(), flags=re.M))


def test_readme_is_short_and_its_two_commands_are_the_makefiles_targets():
    text = README.read_text()
    assert len(text.splitlines()) <= 200, "the README grew past 200 lines: move the detail into docs/"
    section = text.split("## The two commands", 1)[1].split("\n## ", 1)[0]
    block = re.search(r"```sh\n(.*?)```", section, flags=re.S).group(1)
    commands = [line.split("#")[0].split() for line in block.splitlines() if line.strip()]
    assert [c[:2] for c in commands] == [["make", "demo"], ["make", "test"]]
    assert {"demo", "test"} <= make_targets()
    # and the Makefile's test target is what runs the suite, the docs build included
    recipe = (ROOT / "Makefile").read_text().split("\ntest:", 1)[1].split("\n\n", 1)[0]
    assert "pytest" in recipe


LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def relative_links(path: Path) -> list[str]:
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)  # code blocks hold no links
    text = re.sub(r"`[^`\n]*`", "", text)
    return [t for t in LINK.findall(text) if not re.match(r"[a-z][a-z0-9+.-]*:", t)]


def anchors(path: Path) -> set[str]:
    """The ids MkDocs' toc extension gives the headings (lower case, punctuation dropped, spaces to dashes)."""
    out = set()
    for title in re.findall(r"^#{1,6} (.+)$", re.sub(r"```.*?```", "", path.read_text(), flags=re.S), flags=re.M):
        slug = re.sub(r"[^\w\- ]", "", title.replace("`", "").strip().lower())
        out.add(re.sub(r"[\s]+", "-", slug))
    return out


def test_every_relative_link_in_the_readme_and_the_pages_resolves():
    pages = [README, *sorted(DOCS.glob("*.md"))]
    assert len(pages) >= 10
    broken = []
    for page in pages:
        for target in relative_links(page):
            file, _, anchor = unquote(target).partition("#")
            dest = (page.parent / file).resolve() if file else page
            if not dest.exists():
                broken.append(f"{page.relative_to(ROOT)}: {target} (no such file)")
            elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
                broken.append(f"{page.relative_to(ROOT)}: {target} (no such heading)")
    assert not broken, "\n".join(broken)


def test_the_link_checker_finds_a_broken_link(tmp_path):
    page = tmp_path / "p.md"
    page.write_text("# A `Title`, here\n\n[ok](#a-title-here) [bad](missing.md) ![fig](figures/none.png) "
                    "`[not](a-link.md)` [web](https://example.org)\n")
    assert relative_links(page) == ["#a-title-here", "missing.md", "figures/none.png"]
    assert anchors(page) == {"a-title-here"}
