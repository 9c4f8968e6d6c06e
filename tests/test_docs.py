"""The documentation's copied numbers are the notebook's, its example runs and says what it prints."""

import io
import json
import re
from contextlib import redirect_stdout
from pathlib import Path

import pytest

ROOT = Path(__file__).parent.parent
PAGES = [ROOT / "README.md", ROOT / "docs" / "statistics.md"]


GPU_RESULTS = ROOT / "benchmarks" / "results" / "2026-12-17-h100"


def _tables(text: str) -> list[list[str]]:
    """Every sensitivity table of a page, in order: its header, separator and rows."""
    lines, tables = text.splitlines(), []
    for start, line in enumerate(lines):
        if line.startswith("| factor | level |"):
            end = next((i for i in range(start, len(lines)) if not lines[i].startswith("|")), len(lines))
            tables.append(lines[start:end])
    return tables


def _notebook_05_output() -> list[str]:
    nb = json.loads((ROOT / "notebooks" / "05_convergence_statistics.ipynb").read_text())
    printed = ["".join(out.get("text", "")) for cell in nb["cells"] if cell["cell_type"] == "code"
               and "SENSITIVITY_TABLE_HEADER" in "".join(cell["source"]) for out in cell["outputs"]]
    return "".join(printed).splitlines()


def _short(x: float, spec: str) -> str:
    """x formatted as the tables write it: 1.1e9 and 4.29e-6, not 1.1e+09 and 4.29e-06."""
    return format(x, spec).replace("e+0", "e").replace("e-0", "e-").replace("e+", "e")


def _gpu_rows() -> list[dict]:
    return json.loads((GPU_RESULTS / "sensitivity.json").read_text())["rows"]


def test_sensitivity_tables_are_the_gpu_runs_and_notebook_05s_output():
    """README and benchmarks/README.md: the GPU table; docs/statistics.md: the GPU table, then notebook 05's (its
    stored output)."""
    import jaxleg
    gpu = (jaxleg.SENSITIVITY_TABLE_HEADER + "\n" + "\n".join(map(jaxleg.format_sensitivity_row, _gpu_rows()))
           ).splitlines()
    notebook = _notebook_05_output()
    [cpu] = _tables("\n".join(notebook))
    assert _tables((ROOT / "README.md").read_text()) == [gpu]
    assert _tables((ROOT / "benchmarks" / "README.md").read_text()) == [gpu]
    statistics = (ROOT / "docs" / "statistics.md").read_text()
    assert _tables(statistics) == [gpu, cpu]
    settings = notebook[0]  # "32 legs a cell, 3 s, tol 0.05, hold 1 s, seed 0, ..."
    legs, duration = settings.split(" legs a cell, ")[0], settings.split(", ")[1]
    assert f"the same study in notebook 05 ({legs} legs a cell, {duration}, " in " ".join(statistics.split())


def test_the_gpu_table_bears_out_the_reading():
    """The statements of the README and docs/statistics.md, on the GPU table's rows."""
    import jaxleg
    rows, run = _gpu_rows(), json.loads((GPU_RESULTS / "sensitivity.json").read_text())["settings"]
    failed = [claim for claim, holds in jaxleg.sensitivity_reading(rows).items() if not holds]
    assert not failed, failed
    assert {r["legs"] for r in rows} == {run["legs"]} == {16384} and run["dtype"] == "float32"
    paper = next(r for r in rows if (r["factor"], r["level"]) == ("strategy", "com + rls-sqrt"))
    readme = " ".join((ROOT / "README.md").read_text().split())
    assert f"converges on none of the 16 384 legs (95 % interval [0, {paper['converged_ci95'][1]:.1g}])" in readme
    for page in ("README.md", "docs/statistics.md"):
        text = " ".join((ROOT / page).read_text().split())
        assert (f"16 384 legs a cell, {run['duration_s']:g} s, tol 5 % held for the last 1 s, float32, seed "
                f"{run['seed']}" in text), page
        assert f"jax {run['versions']['jax']}" in text and "H100" in run["device"], page


def test_float32_against_float64_on_the_gpu_meets_the_criterion():
    """benchmarks/README.md's issue-16 table: the same 16 384 legs, ideal scenario; float32's median final error
    within 10x of float64's, the converged fractions equal."""
    f32, f64 = (json.loads((GPU_RESULTS / f"ideal_{d}_summary.json").read_text()) for d in ("float32", "float64"))
    assert f32["scenario"] == f64["scenario"] == "ideal" and f32["legs"] == f64["legs"] == 16384
    assert (f32["dtype"], f64["dtype"]) == ("float32", "float64") and f32["seed"] == f64["seed"]
    ratio = f32["final_rel_error"]["p50"] / f64["final_rel_error"]["p50"]
    assert ratio < 10 and f32["converged_fraction"] == f64["converged_fraction"]
    text = (ROOT / "benchmarks" / "README.md").read_text()
    for s in (f32, f64):
        e = s["final_rel_error"]
        row = (f"| {s['dtype']} | 16 384 | {s['converged_fraction']:.3f} [{s['converged_ci95'][0]:.3f}, "
               f"{s['converged_ci95'][1]:.3f}] | {_short(e['p50'], '.3g')} [{_short(e['p50_ci95'][0], '.3g')}, "
               f"{_short(e['p50_ci95'][1], '.3g')}]")
        assert row in text, row
    assert f"({ratio:.1f}x float64's)" in text
    precision = " ".join((ROOT / "docs" / "precision.md").read_text().split())
    assert (f"median final error of {_short(f32['final_rel_error']['p50'], '.3g')} in float32 and "
            f"{_short(f64['final_rel_error']['p50'], '.3g')} in float64, every leg converged in both") in precision
    assert f32["converged_fraction"] == 1.0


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


@pytest.mark.parametrize("run, options", [("ideal", "`--scenario ideal`"), ("realistic", "`--scenario realistic`"),
                                          ("composite", "`--controller slotine-li --estimator composite`"),
                                          ("rls_physical", "`--params inertial --estimator rls-physical`")])
def test_issue_19s_gpu_rows_are_the_stored_runs(run, options):
    """benchmarks/README.md's targets table, each row against the summary its run wrote (65 536 legs, 10 s,
    float32, the Pallas kernels that --kernel auto chose)."""
    s = json.loads((GPU_RESULTS / f"mc_{run}_summary.json").read_text())
    assert (s["legs"], s["dtype"], s["config"]["execution"]["kernel"], s["config"]["loop"]["n_steps"]) == (
        65536, "float32", "pallas", 1000)
    row = next(line for line in (ROOT / "benchmarks" / "README.md").read_text().splitlines()
               if line.startswith("| ") and f"| {options} |" in line)
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[3] == f"{_short(s['plant_steps_per_s'], '.3g')} (chunks of 16 384)"
    assert cells[4] == f"{s['compile_s']:.1f}" and s["layout"]["chunk"] == 16384
    assert cells[6] == f"converged {s['converged_fraction']:.3f}, final p50 {_short(s['final_rel_error']['p50'], '.3g')}"


def test_the_chunk_size_claim_is_the_second_machines_runs():
    """docs/monte-carlo.md's ratio and benchmarks/README.md's one-chunk row, from the log of those two runs."""
    log = (GPU_RESULTS / "second_machine.log").read_text()
    chunks = [int(c) for c in re.findall(r"chunks of (\d+) legs", log)]
    speed = [float(x) for x in re.findall(r"throughput ([0-9.e+]+) leg plant steps/s", log)]
    compile_s = re.findall(r"compile ([0-9.]+) s", log)
    assert chunks == [16384, 65536] and len(speed) == 2
    docs = " ".join((ROOT / "docs" / "monte-carlo.md").read_text().split())
    assert f"ran at {speed[0] / speed[1]:.2f}x the speed of one chunk of 65 536" in docs
    bench = (ROOT / "benchmarks" / "README.md").read_text()
    assert f"| `--scenario realistic --chunk 65536` | >= 3e9 | **{_short(speed[1], '.2g')}** | {compile_s[1]} |" in bench
    assert f"went from {_short(speed[0], '.3g')} (chunks of 16 384, the same call) to\n  {_short(speed[1], '.2g')}" in bench
    changelog = " ".join((ROOT / "CHANGELOG.md").read_text().split())
    assert f"realistic scenario {speed[1] / speed[0]:.2f}x faster in one chunk of 65 536" in changelog
