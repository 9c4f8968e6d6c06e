"""The documentation's copied numbers are the notebook's, its example runs and says what it prints."""

import io
import json
import re
from contextlib import redirect_stdout
from pathlib import Path

import pytest

ROOT = Path(__file__).parent.parent
PAGES = [ROOT / "README.md", ROOT / "docs" / "statistics.md"]


def _table(lines):
    start = next(i for i, line in enumerate(lines) if line.startswith("| factor | level |"))
    end = next((i for i in range(start, len(lines)) if not lines[i].startswith("|")), len(lines))
    return lines[start:end]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_sensitivity_table_is_notebook_05s_output(page):
    nb = json.loads((ROOT / "notebooks" / "05_convergence_statistics.ipynb").read_text())
    printed = ["".join(out.get("text", "")) for cell in nb["cells"] if cell["cell_type"] == "code"
               and "SENSITIVITY_TABLE_HEADER" in "".join(cell["source"]) for out in cell["outputs"]]
    notebook = "".join(printed).splitlines()
    text = page.read_text()
    assert _table(text.splitlines()) == _table(notebook)
    settings = notebook[0]  # "32 legs a cell, 3 s, tol 0.05, hold 1 s, seed 0, ..."
    legs, duration = settings.split(" legs a cell, ")[0], settings.split(", ")[1]
    assert f"(notebook 05: {legs} legs a cell, {duration}, " in " ".join(text.split())


def test_readme_library_example_prints_what_its_comment_says():
    readme = (ROOT / "README.md").read_text()
    code = re.search(r"## As a library\n\n```python\n(.*?)```", readme, re.S).group(1)
    claim = re.search(r"print\(.*\)\s+# ([0-9.e+-]+) after 10 s", code).group(1)
    out = io.StringIO()
    with redirect_stdout(out):
        exec(compile(code, "README.md", "exec"), {})
    assert f"{float(out.getvalue()):.1e}" == f"{float(claim):.1e}"


def test_every_page_of_the_site_is_in_its_navigation_and_every_link_of_the_readme_exists():
    nav = (ROOT / "mkdocs.yml").read_text()
    for page in sorted((ROOT / "docs").rglob("*")):
        if page.suffix in (".md", ".ipynb"):
            assert str(page.relative_to(ROOT / "docs")) in nav, page
    for target in re.findall(r"\]\(([^)#]+)\)", (ROOT / "README.md").read_text()):
        assert (ROOT / target).exists(), target
