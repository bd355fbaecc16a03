"""The README's examples run as written: the plant-interface example drives the Fig. 2 sweep."""

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def python_blocks():
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_readme_plant_example_runs(capsys):
    blocks = [b for b in python_blocks() if "class SpringPlant(Plant)" in b]
    assert len(blocks) == 1
    namespace: dict = {}
    exec(compile(blocks[0], "README.md", "exec"), namespace)
    metrics = namespace["metrics"]
    assert metrics["speeds"]["1"]["hysteresis_offset_N"] == 0.0
    assert abs(metrics["speeds"]["1"]["rise_slope_N_per_mm"] - 4.0) < 1e-9
    assert capsys.readouterr().out.strip() == "0.0"


def test_readme_names_both_commands():
    text = README.read_text()
    assert "make demo" in text and "make test" in text
