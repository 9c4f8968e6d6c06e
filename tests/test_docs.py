"""Numbers the README copies from a notebook's committed output are the ones that notebook printed."""

import json
from pathlib import Path

ROOT = Path(__file__).parent.parent


def _table(lines):
    start = next(i for i, line in enumerate(lines) if line.startswith("| factor | level |"))
    end = next((i for i in range(start, len(lines)) if not lines[i].startswith("|")), len(lines))
    return lines[start:end]


def test_readme_sensitivity_table_is_notebook_05s_output():
    nb = json.loads((ROOT / "notebooks" / "05_convergence_statistics.ipynb").read_text())
    printed = ["".join(out.get("text", "")) for cell in nb["cells"] if cell["cell_type"] == "code"
               and "SENSITIVITY_TABLE_HEADER" in "".join(cell["source"]) for out in cell["outputs"]]
    notebook = "".join(printed).splitlines()
    readme = (ROOT / "README.md").read_text()
    assert _table(readme.splitlines()) == _table(notebook)
    settings = notebook[0]  # "32 legs a cell, 3 s, tol 0.05, hold 1 s, seed 0, ..."
    legs, duration = settings.split(" legs a cell, ")[0], settings.split(", ")[1]
    assert f"(notebook 05: {legs} legs a cell, {duration}, " in readme.replace("\n", " ")
