"""The documentation's copied numbers are the notebook's, its example runs and says what it prints."""

import io
import json
import math
import re
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np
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


def _benchmarks() -> str:
    """The benchmark pages' text: benchmarks/README.md (the current results), then benchmarks/HISTORY.md (the dated
    records, each figure kept where it was stated)."""
    return "\n".join((ROOT / "benchmarks" / name).read_text() for name in ("README.md", "HISTORY.md"))


def _short(x: float, spec: str) -> str:
    """x formatted as the tables write it: 1.1e9 and 4.29e-6, not 1.1e+09 and 4.29e-06."""
    return format(x, spec).replace("e+0", "e").replace("e-0", "e-").replace("e+", "e")


def _two(x: float) -> str:
    """x to two figures as the tables write it: 0.36, 9.3e-4, 5.0e-14."""
    return _short(x, ".2g" if abs(x) >= 0.01 else ".1e")


STUDY = ROOT / "benchmarks" / "results" / "2026-12-22-cpu" / "sensitivity.json"


def _study() -> dict:
    return json.loads(STUDY.read_text())


def test_sensitivity_tables_are_the_committed_run():
    """README and docs/statistics.md: the committed CPU run's table, each row formatted from its stored row."""
    import jaxleg
    study = _study()
    table = (jaxleg.study.TABLE_HEADER + "\n" + "\n".join(map(jaxleg.study.format_row, study["rows"]))
             ).splitlines()
    assert _tables((ROOT / "README.md").read_text()) == [table]
    assert _tables((ROOT / "docs" / "statistics.md").read_text()) == [table]
    assert [(r["factor"], r["level"]) for r in study["rows"]] == [(c.factor, c.level) for c in jaxleg.study.SENSITIVITY]
    assert study["complete"] and all(r["scenario"].startswith("realistic") for r in study["rows"])


def test_the_committed_table_bears_out_the_reading_and_the_headline():
    """The reading's statements on the committed rows; the pages name the run and print the verdict's ranges."""
    import jaxleg
    from jaxleg import montecarlo
    study = _study()
    rows, run = study["rows"], study["settings"]
    failed = [claim for claim, holds in jaxleg.study.reading(rows).items() if not holds]
    assert not failed, failed
    assert {r["legs"] for r in rows} == {run["legs"]} == {2048} and run["dtype"] == "float32"
    assert run["device"] == "cpu:cpu" and run["duration_s"] == 5.0
    paper = next(r for r in rows if (r["factor"], r["level"]) == ("strategy", "com + rls-sqrt"))
    fraction = lambda r, suffix="": (
        f"{montecarlo.format_fraction(r['converged_fraction' + suffix])} (95 % interval "
        f"[{', '.join(map(montecarlo.format_fraction, r['converged_ci95' + suffix]))}])")
    for page in ("README.md", "docs/statistics.md"):
        text = " ".join((ROOT / page).read_text().split())
        assert (f"2 048 legs a cell, {run['duration_s']:g} s, tol 5 % held for the last 1 s, cutoff 1 %, float32, "
                f"seed {run['seed']}" in text), page
        assert f"jax {run['versions']['jax']}" in text and f"mujoco {run['versions']['mujoco']}" in text, page
        for line in jaxleg.study.verdict_ranges(rows):
            assert f"- {line}" in text, (page, line)
    readme = " ".join((ROOT / "README.md").read_text().split())
    assert f"converges on the well-determined directions on a fraction {fraction(paper)} of the legs" in readme
    assert f"on all five directions on a fraction {fraction(paper, '_all_directions')}" in readme


def test_the_benchmarks_page_counts_the_study_s_cells_runs_and_minutes():
    rows = _study()["rows"]
    distinct = [r for r in rows if "same_run_as" not in r]
    minutes = sum(r["compile_s"] + r["run_s"] for r in distinct) / 60
    text = " ".join(_benchmarks().split())
    assert f"({len(rows)} cells, {len(distinct)} distinct runs:" in text
    assert f"distinct runs compiled and ran in {minutes:.0f} minutes together" in text
    real = next(line for line in (STUDY.parent / "sensitivity.log").read_text().splitlines() if line.startswith("real"))
    wall = int(real.split()[1].split("m")[0]) + float(real.split("m")[1].rstrip("s")) / 60
    assert f"({wall:.0f} minutes of wall clock with the tuning" in text


def test_the_gpu_study_agrees_with_the_cpu_study():
    """The H100 run of 16 384 legs a cell: every interval overlaps the CPU run's, the reading holds, the page's counts."""
    import jaxleg
    gpu = json.loads((ROOT / "benchmarks" / "results" / "2026-12-22-h100" / "sensitivity.json").read_text())
    cpu = {(r["factor"], r["level"]): r for r in _study()["rows"]}
    assert gpu["complete"] and gpu["settings"]["legs"] == 16384 and gpu["settings"]["dtype"] == "float32"
    for row in gpu["rows"]:
        other = cpu[(row["factor"], row["level"])]
        for key in ("converged_ci95", "converged_ci95_all_directions"):
            (low, high), (other_low, other_high) = row[key], other[key]
            assert low <= other_high and other_low <= high, (row["factor"], row["level"], key)
    failed = [claim for claim, holds in jaxleg.study.reading(gpu["rows"]).items() if not holds]
    assert not failed, failed
    cell = {(r["factor"], r["level"]): r for r in gpu["rows"]}
    assert cell[("velocity noise", "0.1 rad/s")]["converged"] == 1
    assert cell[("strategy", "inertial + rls-physical")]["converged_all_directions"] == 16382
    distinct = [r for r in gpu["rows"] if "same_run_as" not in r]
    text = " ".join(_benchmarks().split())
    assert (f"the same {len(distinct)} distinct runs compiled and ran in "
            f"{sum(r['compile_s'] + r['run_s'] for r in distinct):.0f} s together "
            f"({sum(r['compile_s'] for r in distinct):.0f} s of it compiling)") in text


def test_the_scenario_s_values_are_the_documented_ones():
    """docs/statistics.md's table of the realistic scenario's values: each one the scenario's, with its source."""
    import jaxleg
    realistic = jaxleg.scenarios.scenario("realistic")
    text = (ROOT / "docs" / "statistics.md").read_text()
    for field, shown in (("q_noise", "1.0e-5 rad"), ("qd_noise", "1.4e-3 rad/s"), ("friction", "0.2 N m"),
                         ("damping", "0.01 N m s/rad"), ("sensor_bias", "0.05 N m"), ("mass_spread", "+-10 %"),
                         ("inertia_spread", "+-20 %")):
        value = getattr(realistic, field)
        assert f"| `{field}` | {shown} |" in text, field
        number = float(shown.split()[0].lstrip("+-"))
        assert number == (value * 100 if "%" in shown else value), field


def test_float32_against_float64_on_the_gpu_meets_the_criterion():
    """benchmarks/README.md's precision table: the same 16 384 legs, ideal scenario; float32's median final error
    within 10x of float64's, the converged fractions equal."""
    f32, f64 = (json.loads((GPU_RESULTS / f"ideal_{d}_summary.json").read_text()) for d in ("float32", "float64"))
    assert f32["scenario"] == f64["scenario"] == "ideal" and f32["legs"] == f64["legs"] == 16384
    assert (f32["dtype"], f64["dtype"]) == ("float32", "float64") and f32["seed"] == f64["seed"]
    ratio = f32["final_rel_error"]["p50"] / f64["final_rel_error"]["p50"]
    assert ratio < 10 and f32["converged_fraction"] == f64["converged_fraction"]
    text = _benchmarks()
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


GPU_TARGETS = ROOT / "benchmarks" / "results" / "2026-12-22-h100" / "targets"


@pytest.mark.parametrize("run, options", [("ideal", "`--scenario ideal`"), ("realistic", "`--scenario realistic`"),
                                          ("composite", "`--controller slotine-li --estimator composite`"),
                                          ("rls_physical", "`--params inertial --estimator rls-physical`")])
def test_the_gpu_target_rows_are_the_stored_runs(run, options):
    """benchmarks/README.md's targets table, each row against its run's lines in the stored log (65 536 legs,
    10 s, float32, the Pallas kernels that --kernel auto chose) and, where it came back, its summary."""
    log = (GPU_TARGETS / "first.log").read_text()
    runs = log.split("jaxleg montecarlo: kernel ")[1:]
    mine = [r for r in runs if r.startswith("pallas") and "65536 legs, CoM" in r and f"/tmp/mc_{run}/summary.json" in r]
    assert len(mine) == 1 and "it applies here" in mine[0]
    speed = float(re.search(r"throughput ([0-9.e+]+) leg plant steps/s", mine[0]).group(1))
    compile_s = float(re.search(r"compile ([0-9.]+) s", mine[0]).group(1))
    converged = int(re.search(r"converged fraction +\S+ \((\d+) of 65536 legs\)", mine[0]).group(1))
    if (GPU_TARGETS / f"mc_{run}_summary.json").exists():
        s = json.loads((GPU_TARGETS / f"mc_{run}_summary.json").read_text())
        assert (s["legs"], s["dtype"], s["config"]["execution"]["kernel"], s["converged"]) == (
            65536, "float32", "pallas", converged)
        assert _short(s["plant_steps_per_s"], ".3g") == _short(speed, ".3g")
    history = (ROOT / "benchmarks" / "HISTORY.md").read_text()
    h100 = history[history.index("### The GPU targets on one H100 (2026-12-22)"):]
    row = next(line for line in h100.splitlines() if line.startswith("| ") and f"| {options} |" in line)
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[3] == _short(speed, ".3g") and cells[4] == f"{compile_s:.1f}"
    assert cells[6].startswith(f"converged {converged:,} of 65 536".replace(",", " "))


H200_24 = ROOT / "benchmarks" / "results" / "2026-12-24-h200"


def _h200_section() -> str:
    text = (ROOT / "benchmarks" / "README.md").read_text()
    start = text.index("### The GPU targets and MuJoCo Warp on one H200 (2026-12-24)")
    return text[start:text.index("\n## ", start)]


@pytest.mark.parametrize("run, options", [("ideal", "`--scenario ideal`"), ("realistic", "`--scenario realistic`"),
                                          ("composite", "`--controller slotine-li --estimator composite`"),
                                          ("physical", "`--params inertial --estimator rls-physical`")])
def test_the_h200_target_rows_are_the_stored_runs(run, options):
    """benchmarks/README.md's H200 targets table (2026-12-24), each row against its run's summary.json: 65 536 legs,
    float32, the Pallas kernels, the target met where the figure reaches it."""
    s = json.loads((H200_24 / f"leg_{run}_new.json").read_text())
    assert (s["legs"], s["dtype"], s["config"]["execution"]["kernel"], s["devices"]) == (
        65536, "float32", "pallas", ["gpu:NVIDIA H200"])
    row = next(line for line in _h200_section().splitlines() if line.startswith("| ") and f"| {options} |" in line)
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[3] == _short(s["plant_steps_per_s"], ".3g") and cells[4] == f"{s['compile_s']:.1f}"
    assert cells[5] == ("met" if s["plant_steps_per_s"] >= float(cells[2].removeprefix(">= ")) else "not met")
    spaced = lambda n: f"{n:,}".replace(",", " ")  # noqa: E731
    assert cells[6] == (f"converged {spaced(s['converged'])} of 65 536, all directions "
                        f"{spaced(s['converged_all_directions'])}")


def test_the_h200_compile_row_is_the_four_runs():
    """The compile row: the four runs' compile times, those within 10 s first, and how many are over."""
    compile_s = {run: json.loads((H200_24 / f"leg_{run}_new.json").read_text())["compile_s"]
                 for run in ("ideal", "realistic", "composite", "physical")}
    within = sorted(f"{c:.1f}" for c in compile_s.values() if c <= 10)
    over = [n for n, c in compile_s.items() if c > 10]
    assert over == ["composite", "physical"]
    assert (f"| Monte Carlo compile | | <= 10 s | {', '.join(within)}; composite {compile_s['composite']:.1f}, "
            f"rls-physical {compile_s['physical']:.1f} | | not met (two of four) | |") in _h200_section()


def test_the_panda_on_cpu_mjwarp_sentence_is_the_stored_run():
    """HISTORY.md's checks of robot_mjwarp.py on this CPU's Warp backend (the effective inertia's gains, then
    hold_law), from the JSON each wrote."""
    flat = " ".join((ROOT / "benchmarks" / "HISTORY.md").read_text().split())
    for name in ("robot_mjwarp_panda", "robot_mjwarp_panda_hold_law"):
        run = json.loads((ROOT / "benchmarks" / "results" / "2026-12-24-cpu" / f"{name}.json").read_text())
        assert (run["robot"], run["arms"], run["duration_s"]) == ("panda", 4, 0.05)
        assert "warp-lang 1.20.0" in run["banner"] and f"{name}.json`" in flat
        assert (f"{run['finite']} of {run['arms']} arms finite, within {_short(run['c_gap_rad'], '.2g')} rad of "
                "MuJoCo C (float64) at the end") in flat


def test_the_h200_panda_mjwarp_sentences_are_the_stored_runs():
    """The H200 section's MuJoCo Warp figures for the Panda (16 384 arms, 2 s, warp-lang 1.20.0) from the JSON
    robot_mjwarp.py wrote: under hold_law every arm finite, and the ratios to the vmapped loop and the Pallas
    kernels (agree_panda.json); with the gains on M's diagonal fewer than half finite."""
    text = " ".join(_h200_section().split())
    spaced = lambda n: f"{n:,}".replace(",", " ")  # noqa: E731
    runs = {name: json.loads((H200_24 / f"{name}.json").read_text())
            for name in ("panda_mjwarp", "panda_mjwarp_diagonal_gains")}
    for run in runs.values():
        assert (run["robot"], run["arms"], run["duration_s"]) == ("panda", 16384, 2.0)
        assert "NVIDIA H200" in run["banner"] and "warp-lang 1.20.0" in run["banner"]
    now, diagonal = runs["panda_mjwarp"], runs["panda_mjwarp_diagonal_gains"]
    agree = json.loads((H200_24 / "agree_panda.json").read_text())
    assert now["finite"] == now["arms"] and (f"{_short(now['steps_per_s'], '.3g')} (setup {now['setup_s']:.1f} s), "
                                             f"{spaced(now['arms'])} of {spaced(now['arms'])} arms finite, within "
                                             f"{_short(now['c_gap_rad'], '.2g')} rad of MuJoCo C") in text
    assert (f"the vmapped loop {agree['xla_steps_per_s'] / now['steps_per_s']:.1f}x and the Pallas kernels "
            f"{agree['pallas_steps_per_s'] / now['steps_per_s']:.1f}x MuJoCo Warp") in text
    assert diagonal["finite"] < diagonal["arms"] / 2
    assert f"only {spaced(diagonal['finite'])} of {spaced(diagonal['arms'])} arms stayed finite" in text
    changelog = " ".join((ROOT / "CHANGELOG.md").read_text().split())
    assert f"{_short(now['steps_per_s'], '.3g')} arm plant steps/s, every arm finite" in changelog


def test_the_h200_panda_peers_are_the_stored_runs():
    """The Panda's four GPU rows on one H200 (16 384 arms, 2 s, realistic, HISTORY.md since 2026-12-24): MuJoCo Warp,
    the MJX plant and the vmapped loop from one call's log, the Pallas kernels from the next call's, each figure and
    ratio from its JSON."""
    history = (ROOT / "benchmarks" / "HISTORY.md").read_text()
    text = " ".join(history[history.index("### The Panda's four GPU rows in two calls"):].split())
    peers = H200_24 / "peers"
    warp = json.loads((peers / "panda_mjwarp.json").read_text())
    runs = {k: json.loads((peers / f"panda_{k}_summary.json").read_text()) for k in ("mjx", "xla", "pallas")}
    assert (warp["robot"], warp["arms"], warp["duration_s"], warp["finite"]) == ("panda", 16384, 2.0, 16384)
    assert "NVIDIA H200" in warp["banner"] and "warp-lang 1.20.0" in warp["banner"]
    for name, run in runs.items():
        assert run["legs"] == 16384 and run["dtype"] == "float32" and run["scenario"] == "realistic"
        assert run["devices"] == ["gpu:NVIDIA H200"] and run["config"]["loop"]["n_steps"] == 200
        assert run["config"]["loop"]["plant"] == ("mjx" if name == "mjx" else "jax")
    assert runs["xla"]["config"]["execution"]["kernel"] == "xla"
    assert runs["pallas"]["config"]["execution"]["kernel"] == "pallas"
    one_call = (peers / "peers.log").read_text()
    assert one_call.count("143771 MiB") == 1 and "mjwarp open  panda, 16384 arms" in one_call
    assert one_call.count("throughput ") == 2  # the MJX plant and the vmapped loop; the Pallas row's 100 s ran out
    steps = {k: r["plant_steps_per_s"] for k, r in runs.items()}
    ratio = {k: v / warp["steps_per_s"] for k, v in steps.items()}
    assert (f"native MuJoCo Warp {_short(warp['steps_per_s'], '.3g')} arm plant steps/s "
            f"(setup {warp['setup_s']:.1f} s, 16 384 of 16 384 arms finite), the MJX plant "
            f"{_short(steps['mjx'], '.3g')} (compile {runs['mjx']['compile_s']:.0f} s) and the vmapped loop "
            f"{_short(steps['xla'], '.3g')} (compile {runs['xla']['compile_s']:.1f} s)") in text
    pallas = runs["pallas"]
    assert f"the Pallas kernels {_short(steps['pallas'], '.3g')} (compile {pallas['compile_s']:.0f} s" in text
    assert (f"Against MuJoCo Warp: the vmapped loop {ratio['xla']:.1f}x, the Pallas kernels {ratio['pallas']:.1f}x, "
            f"the MJX plant {ratio['mjx']:.2f}x") in text
    warm = (peers / "peers_warm.log").read_text()
    assert "kernel pallas" in warm and "throughput" not in warm
    changelog = " ".join((ROOT / "CHANGELOG.md").read_text().split())
    assert (f"its compile {pallas['compile_s']:.0f} s): vmapped {ratio['xla']:.1f}x and Pallas {ratio['pallas']:.1f}x "
            "MuJoCo Warp") in changelog


def _gpu_panda_runs(folder: Path, names: tuple, card: str) -> tuple[dict, dict]:
    """A GPU call's MuJoCo Warp row and the Monte Carlo summaries names, checked to be 16 384 Panda arms, 2 s,
    float32, realistic, on card, each summary's plant and kernel those its name says."""
    warp = json.loads((folder / "panda_mjwarp.json").read_text())
    runs = {k: json.loads((folder / f"{k}.json").read_text()) for k in names}
    assert (warp["robot"], warp["arms"], warp["duration_s"], warp["finite"]) == ("panda", 16384, 2.0, 16384)
    assert card in warp["banner"] and "warp-lang 1.20.0" in warp["banner"]
    for name, run in runs.items():
        assert (run["legs"], run["dtype"], run["scenario"], run["devices"]) == (
            16384, "float32", "realistic", [f"gpu:{card}"])
        assert run["config"]["loop"]["plant"] == ("mjx" if "mjx" in name else "jax")
        assert run["config"]["execution"]["kernel"] == ("pallas" if "pallas" in name else "xla")
    return warp, runs


def _cache_compiles(folder: Path, first: dict, pallas: dict, count: int) -> list:
    """The count compile times of a GPU session's second call (call2_cache.log), the first call's Pallas compile
    (its summary first) in its log and more than 5x the Pallas kernels' from the cache, in the second call and in
    the last (its summary pallas): the cache served them."""
    compiles = [float(c) for c in re.findall(r"compile ([0-9.]+) s", (folder / "call2_cache.log").read_text())]
    assert len(compiles) == count
    assert f"compile {first['compile_s']:.1f} s" in (folder / "call1_pallas.log").read_text()
    assert first["compile_s"] > 5 * max(compiles[0], pallas["compile_s"])
    return compiles


def _cache_sentence(first: dict, compiles: list) -> str:
    """How the one-call paragraphs tell the first two calls, up to what the second compiled."""
    return (f"compiled the Pallas kernels into the compile cache (compile {first['compile_s']:.0f} s, "
            f"{_short(first['plant_steps_per_s'], '.3g')}), `cache` served them from it (compile {compiles[0]:.1f} s) "
            "and compiled ")


def _warp_clause(warp: dict) -> str:
    return (f"native MuJoCo Warp {_short(warp['steps_per_s'], '.3g')} (setup {warp['setup_s']:.1f} s, 16 384 of "
            "16 384 arms finite), ")


def test_the_h200_panda_one_call_is_the_stored_runs():
    """Three of the Panda's four GPU rows in one call (gpu_robots.sh all, HISTORY.md since 2026-12-25) after two calls
    that filled the compile cache: each figure, compile time and ratio from its JSON, the call's log holding MuJoCo
    Warp, the vmapped loop and the Pallas kernels and not the MJX plant, the cache's effect from the first two calls'
    logs."""
    history = (ROOT / "benchmarks" / "HISTORY.md").read_text()
    text = " ".join(history[history.index("### The Panda's GPU rows from the compile cache (2026-12-24"):].split())
    one = H200_24 / "one_call"
    warp, runs = _gpu_panda_runs(one, ("panda_xla_summary", "panda_pallas_summary", "call1_panda_pallas_summary"),
                                 "NVIDIA H200")
    xla, pallas, first = (runs[k] for k in ("panda_xla_summary", "panda_pallas_summary",
                                            "call1_panda_pallas_summary"))
    call = (one / "call3_all.log").read_text()
    assert call.count("143771 MiB") == 1 and "mjwarp open  panda, 16384 arms" in call
    started, wrote = "loop.plant = 'mjx'", "wrote /tmp/mc_panda_mjx/"  # the MJX row started and wrote nothing
    assert call.count("throughput ") == 2 and started in call and wrote not in call
    for run in (xla, pallas):
        assert f"throughput {run['plant_steps_per_s']:.3g} leg plant steps/s, compile {run['compile_s']:.1f} s" in call
    compiles = _cache_compiles(one, first, pallas, 2)
    cache = (one / "call2_cache.log").read_text()
    assert started in cache and wrote not in cache and compiles[0] > pallas["compile_s"]
    ratio = lambda r: r["plant_steps_per_s"] / warp["steps_per_s"]  # noqa: E731
    assert _cache_sentence(first, compiles) + f"the vmapped loop ({compiles[1]:.0f} s)" in text
    assert (_warp_clause(warp) + f"the vmapped loop {_short(xla['plant_steps_per_s'], '.3g')} (compile "
            f"{xla['compile_s']:.1f} s) and the Pallas kernels {_short(pallas['plant_steps_per_s'], '.3g')} (compile "
            f"{pallas['compile_s']:.1f} s): against MuJoCo Warp {ratio(xla):.1f}x and {ratio(pallas):.1f}x") in text
    changelog = " ".join((ROOT / "CHANGELOG.md").read_text().split())
    assert (f"the Pallas compile {pallas['compile_s']:.1f} s): vmapped {ratio(xla):.1f}x and Pallas "
            f"{ratio(pallas):.1f}x MuJoCo Warp") in changelog
    mjx = json.loads((H200_24 / "peers" / "panda_mjx_summary.json").read_text())["plant_steps_per_s"]
    peers_warp = json.loads((H200_24 / "peers" / "panda_mjwarp.json").read_text())["steps_per_s"]
    assert f"the earlier peers call's {_short(mjx, '.3g')} ({mjx / peers_warp:.2f}x" in text


def test_the_h100_panda_one_call_is_the_stored_runs():
    """The Panda's four GPU rows in one call (gpu_robots.sh all, one H100) after two calls that filled the compile
    cache: each figure, compile time and ratio from its JSON and the call's log, every row of the four in it, the
    cache's effect from the first two calls' logs, the arm-by-arm counts from the three summaries."""
    text = " ".join(_h200_section().split())
    one = ROOT / "benchmarks" / "results" / "2026-12-25-h100" / "one_call"
    names = ("panda_mjx_summary", "panda_xla_summary", "panda_pallas_summary", "call1_panda_pallas_summary",
             "call2_panda_mjx_summary")
    warp, runs = _gpu_panda_runs(one, names, "NVIDIA H100 80GB HBM3")
    mjx, xla, pallas, first, cached_mjx = (runs[k] for k in names)
    call = (one / "call3_all.log").read_text()
    assert call.count("81559 MiB") == 1 and "mjwarp open  panda, 16384 arms" in call and call.count("throughput ") == 3
    for run in (mjx, xla, pallas):
        assert f"throughput {run['plant_steps_per_s']:.3g} leg plant steps/s, compile {run['compile_s']:.1f} s" in call
    compiles = _cache_compiles(one, first, pallas, 3)
    assert compiles[1] == round(cached_mjx["compile_s"], 1)
    ratio = lambda r: r["plant_steps_per_s"] / warp["steps_per_s"]  # noqa: E731
    assert (_cache_sentence(first, compiles) + f"the MJX plant ({compiles[1]:.0f} s) and the vmapped loop "
            f"({compiles[2]:.1f} s)") in text
    assert (_warp_clause(warp) + f"the MJX plant {_short(mjx['plant_steps_per_s'], '.3g')} (compile "
            f"{mjx['compile_s']:.1f} s), the vmapped loop {_short(xla['plant_steps_per_s'], '.3g')} (compile "
            f"{xla['compile_s']:.1f} s) and the Pallas kernels {_short(pallas['plant_steps_per_s'], '.3g')} (compile "
            f"{pallas['compile_s']:.1f} s): against MuJoCo Warp {ratio(mjx):.2f}x, {ratio(xla):.1f}x and "
            f"{ratio(pallas):.1f}x") in text
    counts = lambda key: " / ".join(f"{r[key]:,}".replace(",", " ") for r in (mjx, xla, pallas))  # noqa: E731
    assert f"converged {counts('converged')} (MJX / vmapped / Pallas), diverged {counts('diverged')}" in text
    changelog = " ".join((ROOT / "CHANGELOG.md").read_text().split())
    assert (f"MJX {ratio(mjx):.2f}x, vmapped {ratio(xla):.1f}x and Pallas {ratio(pallas):.1f}x MuJoCo Warp "
            f"in one call (one H100") in changelog
    script = (ROOT / "benchmarks" / "gpu_robots.sh").read_text()
    assert "  mc panda_mjx 16384 240 " in script[script.index("\ncache)"):]  # the 130 s compile fit


def test_the_h200_leg_mjwarp_rerun_is_the_stored_run():
    """The leg's MuJoCo Warp row again under hold_law (throughput.py's JSON), and the effective inertia's gains
    alone, whose finite count is why the law has its gravity feed-forward."""
    text = " ".join(_h200_section().split())
    rows = {r["variant"]: r for r in json.loads((H200_24 / "leg_throughput_hold_law.json").read_text())["rows"]}
    assert all(r["legs"] == 65536 and r["finite"] == 65536 for r in rows.values())
    pallas, vmapped, warp = (rows[k]["steps_per_s"] for k in ("jax pallas", "jax closed", "mjwarp open"))
    gap = re.search(r"mjwarp open .* 4 legs: ([0-9.e-]+) rad", (H200_24 / "leg_throughput_hold_law.log").read_text())
    assert (f"`jax pallas` {_short(pallas, '.3g')} against `mjwarp open` {_short(warp, '.3g')}: {pallas / warp:.0f}x "
            f"(the vmapped loop {_short(vmapped, '.3g')}: {vmapped / warp:.1f}x), every leg finite, MJWarp within "
            f"{_short(float(gap.group(1)), '.2g')} rad of MuJoCo C on 4 legs") in text
    alone = next(r for r in json.loads((H200_24 / "leg_throughput_effective_gains.json").read_text())["rows"]
                 if r["variant"] == "mjwarp open")
    assert alone["legs"] == 65536 and alone["finite"] < 65536
    panda = json.loads((H200_24 / "panda_mjwarp_effective_gains.json").read_text())
    assert panda["finite"] == panda["arms"] == 16384 and "the Panda's arms all did" in text
    assert f"{alone['finite']:,}".replace(",", " ") + " of 65 536 legs stayed finite" in text


def test_the_h200_warp_leg_parts_and_panda_figures_are_the_stored_runs():
    """The same section's MuJoCo Warp row (throughput.json), the leg's parts and vmapped speeds before and after its
    tree (gpu1.log) and the Panda's paragraph (its log, agreement and MJX summary)."""
    text = " ".join(_h200_section().split())
    rows = {r["variant"]: r for r in json.loads((H200_24 / "throughput.json").read_text())["rows"]}
    assert all(r["legs"] == 65536 and r["finite"] == 65536 for r in rows.values())
    pallas, vmapped, warp = (rows[k]["steps_per_s"] for k in ("jax pallas", "jax closed", "mjwarp open"))
    assert (f"`jax pallas` {_short(pallas, '.3g')} against `mjwarp open` {_short(warp, '.3g')}: {pallas / warp:.0f}x "
            f"(the vmapped loop {_short(vmapped, '.3g')}: {vmapped / warp:.1f}x; `mjx-warp closed` "
            f"{_short(rows['mjx-warp closed']['steps_per_s'], '.3g')})") in text and pallas / warp >= 30
    gap = re.search(r"mjwarp open .* 4 legs: ([0-9.e-]+) rad", (H200_24 / "throughput.log").read_text()).group(1)
    assert (f"| {rows['jax pallas']['compile_s']:.1f}; MJWarp {rows['mjwarp open']['compile_s']:.1f} | met | every "
            f"leg finite; MJWarp within {_short(float(gap), '.2g')} rad of MuJoCo C on 4 legs |") in text
    ideal = json.loads((H200_24 / "leg_ideal_new.json").read_text())
    assert (f"times one `rollout_legs` call ({rows['jax pallas']['run_s']:.2f} s); the ideal Monte Carlo's "
            f"{_short(ideal['plant_steps_per_s'], '.2g')} its run ({ideal['run_s']:.1f} s)") in text
    assert (f"| 30x MuJoCo Warp, 65 536 legs | {pallas / warp:.0f}x (Pallas), {vmapped / warp:.1f}x vmapped (one H200, "
            "2026-12-24, below) | met (Pallas) |") in (ROOT / "benchmarks" / "README.md").read_text()
    changelog = " ".join((ROOT / "CHANGELOG.md").read_text().split())
    assert f"the leg's Pallas kernels {pallas / warp:.0f}x native MuJoCo Warp on 65 536 legs" in changelog
    log = (H200_24 / "gpu1.log").read_text()
    old, new = log.index("== parts old code"), log.index("== parts new code")
    parts = {c: dict(re.findall(r"^(\S[\w ]*?) +([0-9.]+) us/leg$", part, re.M))
             for c, part in (("old", log[old:new]), ("new", log[new:]))}
    for name, said in (("forward dynamics", "forward dynamics"), ("RK4 plant step", "RK4 step"),
                       ("com regressor", "CoM regressor"), ("mass matrix", "mass matrix"),
                       ("inverse dynamics", "inverse dynamics"), ("ctc torque", "computed torque")):
        assert f"{said} {parts['old'][name]} / {parts['new'][name]}" in text, name
    slowed = sorted(parts["new"], key=lambda k: float(parts["new"][k]) / float(parts["old"][k]))[-2:]
    assert set(slowed) == {"com regressor", "ctc torque"} and "the regressor and the torque slowed most" in text
    xla = {c: float(re.search(rf"== realistic_xla {c} code.*?throughput ([0-9.e+]+)", log, re.S).group(1))
           for c in ("old", "new")}
    assert (f"{_short(xla['new'], '.3g')} today against {_short(xla['old'], '.3g')} on the code before the leg's tree"
            in text and f"{xla['new'] / xla['old']:.2f}x" in text)
    agree = json.loads((H200_24 / "agree_panda.json").read_text())
    mjx = json.loads((H200_24 / "panda_mjx_summary.json").read_text())
    assert agree["legs"] == mjx["legs"] == 16384 and agree["devices"] == mjx["devices"] == ["gpu:NVIDIA H200"]
    robots = (H200_24 / "panda_robots.log").read_text()
    conv = re.findall(r"converged fraction +\S+ \((\d+) of 16384", robots)
    div = [int(d) for d in re.findall(r"diverged legs +(\d+)", robots)]
    spaced = lambda n: f"{n:,}".replace(",", " ")  # noqa: E731
    assert (f"vmapped {_short(agree['xla_steps_per_s'], '.3g')} leg plant steps/s (compile "
            f"{agree['xla_compile_s']:.1f} s), the Pallas kernels past their size budget (`--kernel pallas`) "
            f"{_short(agree['pallas_steps_per_s'], '.3g')} (compile {agree['pallas_compile_s']:.0f} s), the MJX plant "
            f"{_short(mjx['plant_steps_per_s'], '.3g')} (compile {mjx['compile_s']:.1f} s)") in text
    assert f"converged {conv[1]} / {conv[0]} (Pallas / vmapped), diverged {spaced(div[1])} / {spaced(div[0])}" in text
    assert f"/ {spaced(div[0])} ({div[1] / 16384:.1%}".replace("%", " %") in text  # the Pallas run's, first named
    assert f"p50 {agree['xla_final_p50']:.3g} both" in text and f"{agree['pallas_final_p50']:.3g}" in text
    assert agree["diverged"] == 1 and math.isinf(agree["final_rel_error"])


def test_the_robot_rows_are_the_stored_runs():
    """benchmarks/README.md's robot figures (GPU rows, the same-arms H100 paragraph, the CPU ratio row) against
    the summaries, logs and laptop.json the runs wrote."""
    text, results = _benchmarks(), ROOT / "benchmarks" / "results"
    flat, spaced = " ".join(text.split()), lambda n: f"{int(n):,}".replace(",", " ")
    for name, robot, plant, joints in (("panda", "Panda", "JAX, vmapped", 9), ("panda_mjx", "Panda", "MJX", 9),
                                       ("ur5", "UR5", "JAX, vmapped", 6)):
        s = json.loads((results / "2026-12-22-h200" / f"{name}_summary.json").read_text())
        assert s["dtype"] == "float32" and s["scenario"] == "realistic" and s["devices"] == ["gpu:NVIDIA H200"]
        diverged = spaced(s["diverged"]) + (f" ({s['diverged'] / s['legs']:.3f})" if s["diverged"] else "")
        row = next(line for line in text.splitlines() if line.startswith(f"| {robot}") and f"| {plant} |" in line)
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert cells[2:] == [spaced(s["legs"]), _short(s["plant_steps_per_s"], ".3g"),
                             f"{s['compile_s']:.1f}", diverged], cells
        if plant != "MJX":
            assert f"({joints} joints, {len(s['identifiability']['singular_values'])} base parameters)" in cells[0]
        if s["diverged"]:
            assert 0.15 < s["diverged"] / s["legs"] < 0.2  # "nearly a fifth"
    h200 = (results / "2026-12-22-h200" / "robots.log").read_text()
    for robot, n in re.findall(r"the robot '(\w+)''s control step is (\d+) operations", h200):
        assert f"the {'Panda' if robot == 'panda' else 'UR5'}'s {spaced(n)}" in flat
    h100 = (results / "2026-12-22-h100" / "panda" / "robots.log").read_text()
    speed = [float(x) for x in re.findall(r"throughput ([0-9.e+]+) leg plant steps/s", h100)]
    compile_s = re.findall(r"compile ([0-9.]+) s, run ([0-9.]+) s", h100)
    diverged = re.findall(r"diverged legs +(\d+)", h100)
    assert len(speed) == 2 and "16384 panda robots" in h100 and "kernel pallas" in h100  # vmapped, then MJX
    assert (f"vmapped {_short(speed[0], '.3g')} leg plant steps/s (compile {compile_s[0][0]} s), MJX "
            f"{_short(speed[1], '.3g')} (compile {compile_s[1][0]} s), {spaced(diverged[0])} and "
            f"{spaced(diverged[1])} diverged") in flat
    assert f"compiled in {compile_s[0][0]} s and run in {compile_s[0][1]} s" in flat
    assert f"the vmapped loop is {speed[0] / speed[1]:.2f}x MJX" in flat
    for name, form in (("laptop_panda", "{ratio}: {ours} against {theirs}"),
                       ("laptop_panda_before", "the same session: {ratio}, {ours} against {theirs}")):
        laptop = json.loads((results / "2026-12-23-cpu" / f"{name}.json").read_text())
        assert laptop["robot"] == "panda.urdf" and laptop["legs"] == 1024 and laptop["duration_s"] == 2.0
        assert form.format(ratio=f"{laptop['ratio']:.2f}x", ours=_short(laptop["montecarlo_steps_per_s"], ".3g"),
                           theirs=_short(laptop["rollout_steps_per_s"], ".3g")) in text, name


def test_the_chunk_size_claim_is_the_second_machines_runs():
    """docs/monte-carlo.md's ratio and HISTORY.md's one-chunk row (2026-12-17), from the log of those two runs."""
    log = (GPU_RESULTS / "second_machine.log").read_text()
    chunks = [int(c) for c in re.findall(r"chunks of (\d+) legs", log)]
    speed = [float(x) for x in re.findall(r"throughput ([0-9.e+]+) leg plant steps/s", log)]
    compile_s = re.findall(r"compile ([0-9.]+) s", log)
    assert chunks == [16384, 65536] and len(speed) == 2
    docs = " ".join((ROOT / "docs" / "monte-carlo.md").read_text().split())
    assert f"ran at {speed[0] / speed[1]:.2f}x the speed of one chunk of 65 536" in docs
    history = (ROOT / "benchmarks" / "HISTORY.md").read_text()
    one_chunk = f"| `--scenario realistic --chunk 65536` | >= 3e9 | **{_short(speed[1], '.2g')}** | {compile_s[1]} |"
    assert one_chunk in history
    assert (f"went from {_short(speed[0], '.3g')} (chunks of 16 384, the same call) to\n"
            f"  {_short(speed[1], '.2g')}") in history
    changelog = " ".join((ROOT / "CHANGELOG.md").read_text().split())
    assert f"realistic scenario {speed[1] / speed[0]:.2f}x faster in one chunk of 65 536" in changelog


CPU_RESULTS = ROOT / "benchmarks" / "results" / "2026-12-17-cpu"
CPU_RESULTS_18 = ROOT / "benchmarks" / "results" / "2026-12-18-cpu"
CPU_RESULTS_23 = ROOT / "benchmarks" / "results" / "2026-12-23-cpu"


def test_the_kernel_agreement_table_is_the_stored_runs():
    """benchmarks/README.md's leg-by-leg table and its reading, from the runs' agreement.json (the GPU's from its
    log) and the CPU run's per-leg final errors."""
    text = _benchmarks()
    log = (GPU_RESULTS / "second_machine.log").read_text()
    gpu = {k: v for k, v in re.findall(r"^  (\w+): (\S+)$", log, re.M)}
    assert (f"| one H100 (compiled Triton kernels) | 4 096 | float32 | {float(gpu['final_rel_error']):.2g} | "
            f"{float(gpu['tracking_rms']):.2g} | the same | {gpu['xla_final_p50']} / {gpu['pallas_final_p50']} |") in text
    assert gpu["converged_equal"] == "True"
    for name, legs, dtype in (("realistic32_4096", "4 096", "float32"), ("realistic32_32", "32", "float32")):
        run = json.loads((CPU_RESULTS / f"agreement_{name}_legs.json").read_text())
        assert run["converged_equal"] and run["dtype"] == dtype
        assert (f"| this CPU (Pallas' interpreter) | {legs} | {dtype} | {_two(run['final_rel_error'])} | "
                f"{_two(run['tracking_rms'])} | the same | {run['xla_final_p50']:.3g} / "
                f"{run['pallas_final_p50']:.3g} |") in text, name
    run = json.loads((CPU_RESULTS / "agreement_realistic64_8_legs.json").read_text())
    assert run["converged_equal"] and run["legs"] == 8
    assert (f"| 8 (0.05 s) | float64 | {_two(run['final_rel_error'])} | {_two(run['tracking_rms'])} "
            "| the same |") in text
    legs = np.load(CPU_RESULTS / "agreement_realistic32_4096_legs.npz")
    d = np.abs(legs["pallas_final_rel_error"] - legs["xla_final_rel_error"]) / legs["xla_final_rel_error"]
    p50, p90 = np.percentile(d, [50, 90])
    reading = " ".join(text.split())
    assert (f"error p50 {_two(p50)}, p90 {_two(p90)}) but {int(np.sum(d > 0.01))} of the 4 096 legs "
            "differ by more than 1 %") in reading


def _kernel_cost_rows(out: str) -> dict:
    """{strategy: its cells} of the table benchmarks/kernel_cost.py prints."""
    return {cells[0]: cells for cells in ([c.strip() for c in line.strip("|").split("|")]
                                          for line in out.splitlines() if line.startswith("| ") and "," in line)}


_grouped = lambda x: f"{int(x):,}".replace(",", " ")


def test_the_former_kernel_cost_table_is_the_stored_run():
    """benchmarks/README.md's kernel-cost table beside the H100 targets, from kernel_cost.py's output with the
    dynamics those targets ran (stored: the link-frame dynamics count differently), and the prose on it."""
    stored = (CPU_RESULTS / "kernel_cost_former_dynamics.md").read_text()
    assert stored.startswith("jax 0.10.2, float32")
    rows = _kernel_cost_rows(stored)
    text = _benchmarks()
    table = _kernel_cost_table(text, rows)
    assert set(table) == set(rows) and len(rows) == 7
    for name, cells in rows.items():
        kernels, ops, moved, compute, memory = cells[2:7]
        figure = lambda x: _short(float(x), ".3g")
        memory_cell = f"**{figure(memory)}**" if name == "realistic, inertial + rls-physical" else figure(memory)
        row = table[name].strip()
        assert row.startswith(f"| {name} | {kernels} | {_grouped(ops)} | {_grouped(moved)} | "
                              f"{figure(compute)} | {memory_cell} |"), cells
        most, over, of = _most_live(cells)
        assert row.endswith(f"| {_grouped(most)} ({over} of {of}{' kernels over 255' if 'ideal' in name else ''}) |")
        if name in ("ideal, com + rls-sqrt", "realistic, inertial + rls-physical"):
            assert f"the most {_grouped(most)}" in text and f"{over} of its {of}" in text
    _assert_the_kernel_cost_reading(rows, text)


def _kernel_cost_cells(cells: list) -> list:
    """A kernel_cost.py row as the 7-column tables of benchmarks/README.md write it."""
    kernels, ops, moved, compute, memory = cells[2:7]
    figure = lambda x: _short(float(x), ".3g")
    most, over, of = _most_live(cells)
    return [cells[0], kernels, _grouped(ops), _grouped(moved), figure(compute), figure(memory),
            f"{_grouped(most)} ({over} of {of})"]


def _against(rows_before: dict, rows_now: dict, names: list, memory: bool) -> list:
    """The README's sentences comparing two kernel_cost.py runs, one a strategy."""
    out = []
    for name in names:
        before, now = float(rows_before[name][3]), float(rows_now[name][3])
        sentence = (f"{name}: {_grouped(before)} to {_grouped(now)} operations a leg plant step "
                    f"({100 * (now / before - 1):.0f} %), {rows_before[name][2]} to {rows_now[name][2]} kernels")
        if memory:
            sentence += (f", memory limit {_short(float(rows_before[name][6]), '.3g')} to "
                         f"{_short(float(rows_now[name][6]), '.3g')}")
        out.append(sentence)
    return out


_NAMES = ["ideal, com + rls-sqrt", "realistic, inertial + rls-physical", "realistic, com + rls-sqrt",
          "realistic, slotine-li + composite"]


def test_the_link_frame_kernel_cost_table_is_the_stored_run():
    """benchmarks/README.md's kernel-cost table of the link-frame dynamics, from kernel_cost.py's output at that
    commit (stored), and what that rewrite changed against the stored former run."""
    link = _kernel_cost_rows((CPU_RESULTS / "kernel_cost_link_frame.md").read_text())
    former = _kernel_cost_rows((CPU_RESULTS / "kernel_cost_former_dynamics.md").read_text())
    text = _benchmarks()
    _assert_kernel_cost_table(text, "### The dynamics in each link's frame", link)
    assert len(link) == 7
    flat = " ".join(text.split())
    for sentence in _against(former, link, _NAMES, memory=False):
        assert sentence in flat, sentence
    changelog = " ".join((ROOT / "CHANGELOG.md").read_text().split())
    ideal, before = link[_NAMES[0]], former[_NAMES[0]]
    assert (f"the paper's loop {_grouped(ideal[3])} operations a leg plant step in {ideal[2]} kernels a control "
            f"step instead of {_grouped(before[3])} in {before[2]}") in changelog


def test_the_estimators_kernel_cost_table_is_the_stored_run():
    """benchmarks/README.md's kernel-cost table after the estimators' cuts, from kernel_cost.py's output at that
    commit (stored), what those cuts changed against the stored link-frame run, and the longer kernels' claim."""
    potter = _kernel_cost_rows((CPU_RESULTS_18 / "kernel_cost_potter.md").read_text())
    link = _kernel_cost_rows((CPU_RESULTS / "kernel_cost_link_frame.md").read_text())
    text = _benchmarks()
    _assert_kernel_cost_table(text, "### The estimators' arithmetic", potter)
    assert len(potter) == 7
    flat = " ".join(text.split())
    for sentence in _against(link, potter, _NAMES, memory=True):
        assert sentence in flat, sentence
    physical = potter[_NAMES[1]]
    ops, kernels, moved = (float(physical[i]) / float(link[_NAMES[1]][i]) for i in (3, 2, 4))
    assert ops < kernels and ops < moved and float(physical[6]) < 1e9
    assert "rls-physical's arithmetic fell by more than its kernels and its traffic: it stayed bound by memory" in flat
    assert f"{_max_ops_sentence(CPU_RESULTS_18 / 'kernel_cost_potter_max_ops.md')}. Whether the GPU" in flat
    assert "every one of them has more than 255 live values" in flat
    longer = _max_ops_rows(CPU_RESULTS_18 / "kernel_cost_potter_max_ops.md")
    assert all(over == of for _, over, of in map(_most_live, longer))
    changelog = " ".join((ROOT / "CHANGELOG.md").read_text().split())
    assert (f"rls-physical {_grouped(physical[3])} operations a leg plant step instead of "
            f"{_grouped(link[_NAMES[1]][3])} (`kernel_cost.py`)") in changelog


def _max_ops_sentence(out) -> str:
    """The README's sentence on kernel_cost.py's rls-physical rows at --max-ops 2000 4000 8000 (out: its output,
    or a stored file of it)."""
    rows = _max_ops_rows(out)
    (k2, m2), (k4, m4), (k8, m8) = ((cells[2], _short(float(cells[6]), ".3g")) for cells in rows)
    return (f"2 000 operations a kernel give {k2} kernels and a memory limit of {m2}, 4 000 give {k4} and {m4}, "
            f"8 000 give {k8} and {m8}")


def _max_ops_rows(out) -> list:
    """kernel_cost.py's rls-physical rows at --max-ops 2000 4000 8000 (out: its output, or a stored file of it)."""
    out = out.read_text() if isinstance(out, Path) else out
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in out.splitlines() if line.startswith("| real")]
    assert [cells[1] for cells in rows] == ["2000", "4000", "8000"], rows
    return rows


def _max_ops_live(out) -> str:
    """The README's words on the most live values of those rows: "231 (0 of 9 over 255), 310 (1 of 5) and ..."."""
    cells = [_most_live(row) for row in _max_ops_rows(out)]
    words = [f"{_grouped(m)} ({o} of {k}{' over 255' if n == 0 else ''})" for n, (m, o, k) in enumerate(cells)]
    return f"{words[0]}, {words[1]} and {words[2]}"


def test_the_carlson_kernel_cost_table_is_the_stored_run():
    """benchmarks/README.md's kernel-cost table after Carlson's triangular root, from kernel_cost.py's output at
    that commit (stored, the live values counted as then), what the root changed against the stored run before
    it, and its longer kernels' claim."""
    rows = _kernel_cost_rows((CPU_RESULTS_18 / "kernel_cost_carlson.md").read_text())
    assert len(rows) == 7 and set(_NAMES) <= set(rows)
    physical = rows[_NAMES[1]]
    assert float(physical[6]) > 1e9
    text = _benchmarks()
    _assert_kernel_cost_table(text, "### Carlson's triangular square root", rows)
    potter = _kernel_cost_rows((CPU_RESULTS_18 / "kernel_cost_potter.md").read_text())
    flat = " ".join(text.split())
    for sentence in _against(potter, rows, _NAMES, memory=True):
        assert sentence in flat, sentence
    assert "rls-physical's memory limit is now above its 1e9 target at the default kernel length" in flat
    for name in rows:  # S's triangle: fewer bytes in every strategy, and no more operations
        assert float(rows[name][4]) < float(potter[name][4]) and float(rows[name][3]) <= float(potter[name][3]), name
    longer = CPU_RESULTS_18 / "kernel_cost_carlson_max_ops.md"
    assert f"{_max_ops_sentence(longer)}. Every one of these kernels has more than 255 live values too" in flat
    assert all(over == of for _, over, of in map(_most_live, _max_ops_rows(longer)))
    changelog = " ".join((ROOT / "CHANGELOG.md").read_text().split())
    before, now = potter[_NAMES[1]], physical
    assert (f"rls-physical {_grouped(now[3])} operations and {_grouped(now[4])} bytes a leg plant step in "
            f"{now[2]} kernels instead of {_grouped(before[3])}, {_grouped(before[4])} and {before[2]}, a memory "
            f"limit of {_short(float(now[6]), '.3g')} instead of {_short(float(before[6]), '.3g')}") in changelog


def _assert_kernel_cost_table(text: str, heading: str, rows: dict):
    """The 7-column kernel-cost table after heading is kernel_cost.py's rows, row for row."""
    table = _strategy_table(text, heading)
    assert set(table) == set(rows)
    for name, cells in rows.items():
        assert table[name] == _kernel_cost_cells(cells), cells


def _most_live(cells) -> tuple[int, int, int]:
    """(most live values, kernels over 255, kernels) of a kernel_cost.py row."""
    return tuple(int(x) for x in re.fullmatch(r"(\d+) \((\d+) of (\d+) over 255\)", cells[8]).groups())


def _registers_reading(rows: dict, before: dict) -> list[str]:
    """The sentences of the registers section on kernel_cost.py's rows now against the stored Carlson run."""
    live = "; ".join(f"{name} {_grouped(_most_live(before[name])[0])} to {_grouped(_most_live(cells)[0])}"
                     for name, cells in rows.items())
    over = [_most_live(cells)[1] for cells in before.values()]
    moved = max(abs(float(cells[4]) / float(before[name][4]) - 1) for name, cells in rows.items())
    return [f"the count as it was): {live}. No kernel",
            f"before, {min(over)} to {max(over)} of each strategy's kernels did",
            f"The operations are the same and the bytes within {100 * moved:.0f} %"]


def _assert_kernel_cost_section(rows: dict, heading: str, before_file: str, reading) -> tuple[dict, str]:
    """The section's table is rows and its sentences reading(rows, before), before the stored kernel_cost.py run
    it compares with; returns (before, the README's text on one line)."""
    text = _benchmarks()
    _assert_kernel_cost_table(text, heading, rows)
    before = _kernel_cost_rows((CPU_RESULTS_18 / before_file).read_text())
    flat = " ".join(text.split())
    for sentence in reading(rows, before):
        assert sentence in flat, sentence
    return before, flat


def test_the_registers_kernel_cost_table_is_the_stored_run():
    """benchmarks/README.md's kernel-cost table after the segmented emission, from kernel_cost.py's output at that
    change (stored), what the emission changed against the stored Carlson run before it, and its longer kernels'
    claim (stored too)."""
    rows = _kernel_cost_rows((CPU_RESULTS_18 / "kernel_cost_segments.md").read_text())
    assert len(rows) == 7 and set(_NAMES) <= set(rows)
    assert all(_most_live(cells)[1] == 0 for cells in rows.values())
    before, flat = _assert_kernel_cost_section(rows, "### A kernel's registers", "kernel_cost_carlson.md",
                                               _registers_reading)
    assert "No kernel of any strategy holds more than 255 values by this count at the default kernel length" in flat
    for name, cells in rows.items():
        assert cells[3] == before[name][3] and abs(float(cells[4]) / float(before[name][4]) - 1) < 0.01, name
    registers = flat[flat.index("### A kernel's registers"):]
    longer = CPU_RESULTS_18 / "kernel_cost_segments_max_ops.md"
    assert f"{_max_ops_sentence(longer)}; their most live values {_max_ops_live(longer)}." in registers
    changelog = " ".join((ROOT / "CHANGELOG.md").read_text().split())
    assert (f"rls-physical's most live values in a kernel {_grouped(_most_live(rows[_NAMES[1]])[0])} instead of "
            f"{_grouped(_most_live(before[_NAMES[1]])[0])}, no kernel of any strategy over 255") in changelog


def _denominator_reading(rows: dict, before: dict) -> list[str]:
    """The sentences of the denominator section on kernel_cost.py's rows now against the registers section's."""
    ops = "; ".join(f"{name} {_grouped(before[name][3])} to {_grouped(cells[3])}" for name, cells in rows.items())
    moved = max(abs(float(cells[4]) / float(before[name][4]) - 1) for name, cells in rows.items())
    return [f"stored run: operations a leg plant step {ops}.",
            f"The bytes a leg plant step are within {math.ceil(100 * moved)} % of it."]


def test_the_denominator_kernel_cost_table_is_the_stored_run():
    """benchmarks/README.md's kernel-cost table after the relative error's denominator moved out of the kernels,
    from kernel_cost.py's output at that change (stored; bytes as operands, as it then counted them), and what it
    changed against the registers section's stored run: fewer operations in every strategy."""
    import jaxleg
    rows = _kernel_cost_rows((CPU_RESULTS_18 / "kernel_cost_denominator.md").read_text())
    assert len(rows) == 7 and set(_NAMES) <= set(rows)
    before, flat = _assert_kernel_cost_section(rows, "### The relative error's denominator",
                                               "kernel_cost_segments.md", _denominator_reading)
    assert all(int(cells[3]) < int(before[name][3]) for name, cells in rows.items())
    n = jaxleg.make_model("inertial", jaxleg.LegParams.default()).basis.shape[1]  # |P theta|: n x n products
    assert f"{n * n} products and sums for rls-physical's {n} parameters" in flat
    changelog = " ".join((ROOT / "CHANGELOG.md").read_text().split())
    assert (f"rls-physical {_grouped(rows[_NAMES[1]][3])} operations a leg plant step instead of "
            f"{_grouped(before[_NAMES[1]][3])}") in changelog


def _operands_reading(rows: dict, loads_before: dict) -> list[str]:
    """The sentences of the operands section on kernel_cost.py's rows now, counted as loads and stores, against
    the stored run before the stacks counted as operands."""
    operands = _kernel_cost_rows((CPU_RESULTS_18 / "kernel_cost_denominator.md").read_text())
    more = [int(operands[name][4]) - int(cells[4]) for name, cells in loads_before.items()]
    return [f"each strategy's were {min(more)} to {max(more)} bytes a leg plant step more"]


def test_the_kernel_cost_rows_are_what_kernel_cost_prints():
    """benchmarks/README.md's kernel-cost table of today's code (the leg on its tree), from benchmarks/kernel_cost.py
    (the counts are jax 0.10.2's, the table's; on another JAX the claims that rls-physical's memory limit is above
    its 1e9 target and that no kernel holds more than 255 values are checked alone); the run of the code before the
    tree (stored) is the step's stages' run (stored, HISTORY.md), and what the stages changed against the code before
    them (commit 35c6ca6), whose own table is the operands section's: what the stacked operands changed against the
    run before them, counted the same way: nothing of kernels, operations or bytes."""
    import subprocess
    import sys

    import jax
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "kernel_cost.py")],
                         capture_output=True, text=True, timeout=900, check=True).stdout
    rows = _kernel_cost_rows(out)
    assert len(rows) == 7 and set(_NAMES) <= set(rows)
    assert float(rows[_NAMES[1]][6]) > 1e9 and all(_most_live(cells)[1] == 0 for cells in rows.values())
    if jax.__version__ != "0.10.2":
        return
    counts = lambda table: {name: cells[2:5] + cells[8:] for name, cells in table.items()}
    stored = _kernel_cost_rows((ROOT / "benchmarks" / "results" / "2026-12-24-cpu" / "kernel_cost_transport.md"
                                ).read_text())
    assert counts(rows) == counts(stored)  # the stored run is today's
    tree = _kernel_cost_rows((CPU_RESULTS_23 / "kernel_cost_tree.md").read_text())  # "one operation more in two rows"
    more = {n: int(stored[n][3]) - int(tree[n][3]) for n in stored}
    assert sorted(more.values()) == [0] * 5 + [1] * 2 and counts(stored).keys() == counts(tree).keys()
    text = _benchmarks()
    _assert_kernel_cost_table(text, "## The Pallas kernels' cost", rows)
    results = ROOT / "benchmarks" / "results" / "2026-12-22-cpu"
    stages = _kernel_cost_rows((results / "kernel_cost_stages.md").read_text())
    before_tree = _kernel_cost_rows((CPU_RESULTS_23 / "kernel_cost_before_tree.md").read_text())
    assert counts(before_tree) == counts(stages)  # "gives the kernels, operations and bytes of the stages' run"
    _assert_kernel_cost_table(text, "### The step's stages", stages)
    before_stages = _kernel_cost_rows((results / "kernel_cost_before_stages.md").read_text())
    changed = [name for name in stages if stages[name][2:4] != before_stages[name][2:4]]
    fewer = {int(before_stages[name][4]) - int(stages[name][4]) for name in stages if name not in changed}
    assert len(fewer) == 1 and min(fewer) > 0 and len(changed) == 1
    flat = " ".join(text.split())
    name = changed[0]
    then, now = before_stages[name], stages[name]
    d = int(before_stages[_NAMES[0]][4]) - int(stages[_NAMES[0]][4])
    assert (f"every other strategy's kernels and operations are the same and its kernels load and store {d} bytes "
            "a leg plant step fewer") in flat
    assert (f"{name}: {then[2]} kernels and {_grouped(then[3])} operations before, {now[2]} and {_grouped(now[3])} "
            f"now, {_grouped(now[4])} bytes ({_grouped(then[4])} before)") in flat
    before, flat = _assert_kernel_cost_section(before_stages, "### A kernel's operands",
                                               "kernel_cost_denominator_loads.md", _operands_reading)
    assert all(cells[2:5] == before[name][2:5] for name, cells in before_stages.items())
    assert "the code before gives the same bytes as today's in every strategy" in flat
    assert "The operations are the same." in flat[flat.index("### A kernel's operands"):]


def test_the_leg_on_its_tree_section_is_the_stored_runs():
    """benchmarks/README.md's "The leg on its tree": the op counts (today's, computed here, and the stored ones of
    the code before), the kernels' counts, the laptop pairs and the H100 call's log."""
    import sys

    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        from _common import plant_step_flops
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    import jax
    import jax.numpy as jnp

    import jaxleg
    text = _benchmarks()
    section = text[text.index("### The leg on its tree"):]
    section = section[:section.index("\n## ")]
    flat = " ".join(section.split())
    p_nom = jax.tree.map(lambda x: x.astype(jnp.float32), jaxleg.LegParams.default())
    now = plant_step_flops(p_nom, jaxleg.LoopConfig(), jaxleg.LoopSettings.default(jnp.float32, p0=1e6),
                           jaxleg.default_multisine(dtype=jnp.float32))
    before = json.loads((CPU_RESULTS_23 / "plant_step_flops_before_tree.json").read_text())
    for key, what in (("plant_step", "an RK4 plant step, operations (`_common.plant_step_flops`)"),
                      ("control_period", "a control period (computed torque, regressor, square-root RLS)"),
                      ("per_plant_step", "a leg plant step, in all")):
        assert f"| {what} | {_grouped(round(before[key]))} | {_grouped(round(now[key]))} |" in section, key
    tree = _kernel_cost_rows((CPU_RESULTS_23 / "kernel_cost_tree.md").read_text())
    old = _kernel_cost_rows((CPU_RESULTS_23 / "kernel_cost_before_tree.md").read_text())
    name = "realistic, com + rls-sqrt"
    assert (f"| the kernels' operations a leg plant step, {name} (`kernel_cost.py`) | {_grouped(old[name][3])} | "
            f"{_grouped(tree[name][3])} |") in section
    more = [int(tree[n][3]) - int(old[n][3]) for n in tree]
    ratio = max(int(tree[n][3]) / int(old[n][3]) for n in tree)
    assert f"the kernels run {min(more)} to {max(more)} operations a leg plant step more (at most {ratio:.2f}x" in flat
    assert ratio <= 1.25  # issue 41's budget for the leg through the generic path
    extra = {n: int(tree[n][2]) - int(old[n][2]) for n in tree}
    assert {n for n, k in extra.items() if k} == {"realistic, slotine-li + composite",
                                                  "realistic, slotine-li + composite, friction columns"}
    assert set(extra.values()) == {0, 1}
    assert (f"takes one kernel more ({tree['realistic, slotine-li + composite'][2]}; "
            f"{tree['realistic, slotine-li + composite, friction columns'][2]} with friction") in flat
    cell = lambda run: f"{_short(run['montecarlo_steps_per_s'], '.3g')}: {run['ratio']:.2f}x"
    laptop = lambda name: json.loads((CPU_RESULTS_23 / f"laptop_{name}.json").read_text())
    for row, name in (("`montecarlo` on its defaults, this CPU (`laptop.py`): leg plant steps/s, against "
                       "`mujoco.rollout`", "leg"), ("the Panda's arms (`laptop.py --robot panda.urdf`)", "panda")):
        assert f"| {row} | {cell(laptop(name + '_before_tree'))} | {cell(laptop(name + '_tree'))} |" in section
    assert laptop("leg_tree")["robot"] is None and laptop("panda_tree")["robot"] == "panda.urdf"
    h100 = ROOT / "benchmarks" / "results" / "2026-12-23-h100" / "leg_pair"
    assert "NVIDIA H100 80GB HBM3" in (h100 / "leg_pair.log").read_text()
    run = {n: json.loads((h100 / f"leg_{n}.json").read_text()) for n in (
        "realistic_old", "realistic_new", "realistic_xla_old", "realistic_xla_new")}
    assert all(r["legs"] == 65536 and r["dtype"] == "float32" and r["converged"] == 65536 for r in run.values())
    speed, compile_s = (lambda n: _short(run[n]["plant_steps_per_s"], ".3g")), (lambda n: f"{run[n]['compile_s']:.1f}")
    xla = run["realistic_xla_new"]["plant_steps_per_s"] / run["realistic_xla_old"]["plant_steps_per_s"]
    assert (f"the Pallas kernels ran {speed('realistic_old')} before and {speed('realistic_new')} after (compile "
            f"{compile_s('realistic_old')} and {compile_s('realistic_new')} s), the vmapped loop (`--kernel xla`) "
            f"{speed('realistic_xla_old')} and {speed('realistic_xla_new')} ({xla:.2f}x; "
            f"compile {compile_s('realistic_xla_old')} and {compile_s('realistic_xla_new')} s), converged 65 536 of "
            "65 536 legs in all four") in " ".join(text[text.index("### The leg on its tree on one H100"):].split())
    h200 = {n: json.loads((H200_24 / f"leg_{n}.json").read_text()) for n in ("realistic_xla_old", "realistic_xla_new")}
    assert all(r["config"]["execution"]["kernel"] == "xla" and r["legs"] == 65536 for r in h200.values())
    speed = lambda n: _short(h200[n]["plant_steps_per_s"], ".3g")  # noqa: E731
    ratio_h200 = h200["realistic_xla_new"]["plant_steps_per_s"] / h200["realistic_xla_old"]["plant_steps_per_s"]
    assert (f"the vmapped loop {speed('realistic_xla_old')} and {speed('realistic_xla_new')} leg plant steps/s "
            f"({ratio_h200:.2f}x; one H100, 2026-12-23, this change's first form: {xla:.2f}x") in flat
    changelog = " ".join((ROOT / "CHANGELOG.md").read_text().split())
    faster = laptop("leg_tree")["montecarlo_steps_per_s"] / laptop("leg_before_tree")["montecarlo_steps_per_s"]
    assert (f"rose by at most {ratio:.2f}x; the leg's CPU Monte Carlo on its defaults runs {faster:.2f}x faster "
            f"({laptop('leg_tree')['ratio']:.2f}x `mujoco.rollout`, {laptop('leg_before_tree')['ratio']:.2f}x before, "
            f"the same session); on one H100 the vmapped loop (`--kernel xla`, not the GPU's default) ran "
            f"{xla:.2f}x as fast as before") in changelog


def test_the_operands_lowering_times_are_the_stored_runs():
    """The operands section's kernel operands, trace and lowering times, from lowering_time.py's JSONs before
    and after the stacks (this CPU, the same options, run one after the other), and the prose on them."""
    before = json.loads((CPU_RESULTS_18 / "lowering_time_denominator.json").read_text())
    now = json.loads((CPU_RESULTS_18 / "lowering_time_stacks.json").read_text())
    assert (now["legs"], now["steps"]) == (before["legs"], before["steps"]) and set(now["rows"]) == set(before["rows"])
    text = _benchmarks()
    section = text[text.index("### A kernel's operands"):]
    total = lambda r: r["trace_s_remembered"] + r["lower_s_remembered"]
    for name, r in now["rows"].items():
        f = before["rows"][name]
        assert (f"| {name} | {_grouped(f['kernel_operands'])} | {_grouped(r['kernel_operands'])} | "
                f"{f['trace_s_remembered']:.1f} | {r['trace_s_remembered']:.1f} | "
                f"{f['lower_s_remembered']:.1f} | {r['lower_s_remembered']:.1f} |") in section, name
        assert r["kernel_operands"] < f["kernel_operands"]
        if name != _NAMES[1]:
            assert all(abs(r[k] - f[k]) < 0.25 for k in ("trace_s_remembered", "lower_s_remembered")), name
    physical = now["rows"][_NAMES[1]], before["rows"][_NAMES[1]]
    assert total(physical[0]) < total(physical[1])
    flat = " ".join(section.split())
    assert (f"rls-physical's trace and lowering take {total(physical[0]):.1f} s instead of {total(physical[1]):.1f} s; "
            "the other strategies' are within 0.25 s of before either way, less than this machine's spread") in flat
    first = json.loads((CPU_RESULTS_18 / "lowering_time_denominator_first.json").read_text())["rows"]
    spread = max(abs(first[name]["trace_s_remembered"] - r["trace_s_remembered"])
                 for name, r in before["rows"].items() if name != _NAMES[1])
    assert first[_NAMES[1]]["kernel_operands"] == physical[1]["kernel_operands"]  # the same code
    assert spread > 0.25 and f"differs from the stored one by up to {spread:.2f} s in those strategies' traces" in flat
    kernels = _kernel_cost_rows((CPU_RESULTS_18 / "kernel_cost_denominator.md").read_text())[_NAMES[1]][2]
    assert f"control step had {_grouped(physical[1]['kernel_operands'])} of them in {kernels} kernels" in flat
    changelog = " ".join((ROOT / "CHANGELOG.md").read_text().split())
    assert (f"rls-physical's control step has {_grouped(physical[0]['kernel_operands'])} kernel operands instead of "
            f"{_grouped(physical[1]['kernel_operands'])}, and traces and lowers in {total(physical[0]):.1f} s instead "
            f"of {total(physical[1]):.1f} s") in changelog


def test_the_in_place_state_rows_are_the_stored_run_and_the_bytes_follow():
    """The in-place section's table, from lowering_time.py's JSON (this CPU), and the bytes it says XLA
    copied a leg plant step before: a row read and written, 4 bytes each way, a control step of 10 plant
    steps; beside kernel_cost.py's bytes (the operands section's stored loads, the code's of that day)."""
    import jaxleg
    run = json.loads((CPU_RESULTS_18 / "lowering_time_in_place.json").read_text())
    assert "float32" in run["banner"] and set(_NAMES) <= set(run["rows"])
    text = _benchmarks()
    start = text.index("### The loop's state updated in place")
    section = text[start:text.index("\n#", start)]
    for name, r in run["rows"].items():
        assert f"| {name} | {r['state_rows']} | {r['state_rows_in_place']} |" in section, name
    loads = _kernel_cost_rows((CPU_RESULTS_18 / "kernel_cost_denominator_loads.md").read_text())
    substeps = jaxleg.LoopConfig().substeps
    copied = lambda name: run["rows"][name]["state_rows_in_place"] * 2 * 4 / substeps
    physical, paper = run["rows"][_NAMES[1]], run["rows"][_NAMES[2]]
    flat = " ".join(section.split())
    moved = _grouped(loads[_NAMES[1]][4])
    assert (f"For rls-physical that is {physical['state_rows_in_place']} rows, {copied(_NAMES[1]):.0f} bytes "
            f"a leg plant step on top of the {moved} its kernels load and store") in flat
    assert f"{100 * copied(_NAMES[1]) / int(loads[_NAMES[1]][4]):.0f} % of the traffic" in flat
    assert (f"for the paper's strategy {paper['state_rows_in_place']} rows, {copied(_NAMES[2]):.0f} bytes a "
            f"leg plant step, beside {loads[_NAMES[2]][4]}") in flat
    rest = [r["state_rows"] - r["state_rows_in_place"] for r in (physical, paper)]
    assert f"At most the rest of the rows ({rest[0]} and {rest[1]})" in flat
    changelog = " ".join((ROOT / "CHANGELOG.md").read_text().split())
    assert (f"({physical['state_rows_in_place']} of rls-physical's {physical['state_rows']} state rows, "
            f"{paper['state_rows_in_place']} of the paper's strategy's {paper['state_rows']};") in changelog


def test_the_first_gpu_calls_time_limits_are_what_the_readme_says():
    """gpu_targets.sh's `first` case: the sum of its steps' timeouts, as benchmarks/README.md states it."""
    script = (ROOT / "benchmarks" / "gpu_targets.sh").read_text()
    case = script[script.index("\nfirst)"):script.index(";;", script.index("\nfirst)"))]
    total = sum(int(n) for n in re.findall(r"timeout (\d+)", case))
    assert total > 0 and f"time-limited (at most {total} s in all)" in _benchmarks()


def test_the_operation_counts_are_plant_step_flops():
    """benchmarks/README.md's op counts of the paper's loop (``_common.plant_step_flops``, float32) at the former
    dynamics, the link-frame commit, Potter's root and Carlson's (the code before the leg ran on its tree), stored
    from those commits (today's: "The leg on its tree", its own test)."""
    former = json.loads((CPU_RESULTS / "plant_step_flops_former_dynamics.json").read_text())
    link = json.loads((CPU_RESULTS / "plant_step_flops_link_frame.json").read_text())
    potter = json.loads((CPU_RESULTS_18 / "plant_step_flops_potter.json").read_text())
    carlson = json.loads((CPU_RESULTS_23 / "plant_step_flops_before_tree.json").read_text())
    text = _benchmarks()
    flat = " ".join(text.split())
    limit = lambda counts: _short(6.7e13 / counts["per_plant_step"], ".2g")
    assert (f"they are {_grouped(carlson['plant_step'])}, {_grouped(carlson['control_period'])} and "
            f"{_grouped(round(carlson['per_plant_step']))}, a limit of {limit(carlson)}") in flat
    section = lambda heading: " ".join(text[text.index(heading):].split())
    link_frame, estimators = section("### The dynamics in each link's frame"), section("### The estimators' arithmetic")
    carlson_section = section("### Carlson's triangular square root")
    for key, what, rls in (("plant_step", "an RK4 plant step", None),
                           ("control_period", "a control period (computed torque, regressor, {} RLS)", ""),
                           ("per_plant_step", "a leg plant step, in all", None)):
        row = lambda name, a, b: (f"| {what.format(name)} | {_grouped(round(a[key]))} | "
                                  f"{_grouped(round(b[key]))} |")
        assert row("Potter", former, link) in link_frame, key
        assert row("Potter", link, potter) in estimators, key
        assert row("square-root", potter, carlson) in carlson_section, key
    assert f"| the op-count limit on one H100 (6.7e13 FLOP/s) | {limit(former)} | {limit(link)} |" in link_frame
    assert (f"the same count gave {_grouped(former['plant_step'])}, {_grouped(former['control_period'])} and "
            f"{_grouped(round(former['per_plant_step']))}") in flat
    changelog = " ".join((ROOT / "CHANGELOG.md").read_text().split())
    assert (f"an RK4 plant step is {_grouped(link['plant_step'])} operations instead of "
            f"{_grouped(former['plant_step'])}") in changelog
    assert (f"a control period of the paper's loop is {_grouped(potter['control_period'])} operations instead of "
            f"{_grouped(link['control_period'])}") in changelog
    assert (f"a control period of the paper's loop is {_grouped(carlson['control_period'])} operations instead of "
            f"{_grouped(potter['control_period'])}") in changelog


def test_the_dynamics_timings_are_the_stored_runs():
    """benchmarks/README.md's Newton-Euler timings before and after the link-frame rewrite, from the two stored
    runs of benchmarks/dynamics.py, and the direction its prose states."""
    def read(name):
        text = (CPU_RESULTS / name).read_text()
        assert "dtype: float64" in text and "N=65536" in text
        return {(m[1], m[2]): float(m[3]) for m in re.finditer(r"(\w+)\s+(lagrangian|newton-e\.)\s+([\d.]+)", text)}
    before, now = read("dynamics_former_dynamics.txt"), read("dynamics.txt")
    flat = " ".join(_benchmarks().split())
    share = lambda run, f: run[(f, "newton-e.")] / run[(f, "lagrangian")]
    for f in ("inverse_dynamics", "mass_matrix", "forward_dynamics", "inertial_regressor"):
        assert (f"| {f.replace('_', ' ')} | {before[(f, 'newton-e.')]:g} | {now[(f, 'newton-e.')]:g} | "
                f"{share(before, f):.2g} | {share(now, f):.2g} |") in flat, f
    assert share(now, "forward_dynamics") >= share(before, "forward_dynamics")
    changelog = " ".join((ROOT / "CHANGELOG.md").read_text().split())
    speedup = before[("mass_matrix", "newton-e.")] / now[("mass_matrix", "newton-e.")]
    assert f"the mass matrix {speedup:.0f}x faster on a CPU" in changelog
    assert "The forward dynamics' fraction did not fall here" in flat


def _strategy_table(text: str, heading: str) -> dict:
    """{strategy: cells} of the first 7-column kernel-cost table of benchmarks/README.md after heading."""
    header = ("| strategy | kernels a control step | operations a leg plant step | bytes a leg plant step | "
              "compute limit | memory limit | most live values in a kernel |")
    lines = text.splitlines()
    first = next(n for n, line in enumerate(lines) if line.startswith(heading))
    at = next(n for n, line in enumerate(lines) if n > first and line.strip() == header) + 2
    rows = {}
    while at < len(lines) and lines[at].strip().startswith("| "):
        cells = [c.strip() for c in lines[at].strip().strip("|").split("|")]
        rows[cells[0]] = cells
        at += 1
    return rows


def _kernel_cost_table(text: str, names) -> dict:
    """{strategy: its line} of benchmarks/README.md's kernel-cost table (8 columns; other tables name the
    strategies too), for the strategies in names."""
    cells_of = lambda line: [c.strip() for c in line.strip().strip("|").split("|")]
    return {cells_of(line)[0]: line for line in text.splitlines()
            if line.strip().startswith("| ") and cells_of(line)[0] in names and len(cells_of(line)) == 8}


def _assert_the_kernel_cost_reading(rows: dict, text: str):
    """The prose below the kernel-cost table, from kernel_cost.py's rows and the table's measured column."""
    flat = " ".join(text.split())
    cells = {name: line.strip().strip("|").split("|") for name, line in _kernel_cost_table(text, rows).items()}
    measured = {name: float(c[6]) for name, c in cells.items() if c[6].strip()}  # the friction rows ran on no GPU
    ops, moved, compute, memory = ({n: float(c[i]) for n, c in rows.items()} for i in (3, 4, 5, 6))
    physical, paper = "realistic, inertial + rls-physical", "realistic, com + rls-sqrt"
    assert (f"rls-physical has only {ops[physical] / ops[paper]:.2g}x the paper's arithmetic but "
            f"{moved[physical] / moved[paper]:.0f}x its memory traffic") in flat
    assert f"live across each of its {int(rows[physical][2]) - 1} cuts" in flat
    ratio = measured[physical] / memory[physical]
    assert f"It ran at {100 * ratio:.0f} % of that memory limit" in flat and measured[physical] < 1e9
    assert 0.2 < ratio < 0.3 and "measured speed is a quarter of its HBM limit" in flat
    one_chunk = float(re.search(r"\| realistic, one chunk \|[^\n]*?\| \*\*(\S+)\*\* \|", text).group(1))
    shares = [measured[n] / compute[n] for n in measured if n != physical] + [one_chunk / compute[paper]]
    assert (f"ran at {100 * min(shares):.0f} to {100 * max(shares):.0f} % of their compute limit "
            f"({_short(one_chunk, '.2g')} in one chunk: {100 * one_chunk / compute[paper]:.0f} %)") in flat


def test_the_longer_kernels_rerun_is_the_stored_output():
    """HISTORY.md's 2026-12-18 rls-physical sentence at --max-ops 2000 4000 8000 was not stored; its rerun on
    2026-12-24's code is, and the sentence after it is that output."""
    out = ROOT / "benchmarks" / "results" / "2026-12-24-cpu" / "kernel_cost_max_ops.md"
    assert "jax 0.10.2" in out.read_text()
    flat = " ".join((ROOT / "benchmarks" / "HISTORY.md").read_text().split())
    assert (f"the same command) {_max_ops_sentence(out)}; their most live values {_max_ops_live(out)}.") in flat


def test_the_lowering_times_now_are_the_stored_runs():
    """The estimators' section's trace and lowering times, from lowering_time.py's JSON of the former dynamics'
    run and of today's (both this CPU, the same options), and the direction its prose states."""
    former = json.loads((CPU_RESULTS / "lowering_time.json").read_text())
    now = json.loads((ROOT / "benchmarks" / "results" / "2026-12-18-cpu" / "lowering_time.json").read_text())
    assert (now["legs"], now["steps"]) == (former["legs"], former["steps"]) and "jax 0.10.2" in now["banner"]
    text = _benchmarks()
    assert set(now["rows"]) == set(former["rows"])
    for name, r in now["rows"].items():
        f = former["rows"][name]
        assert (f"| {name} | {f['trace_s_remembered']:.1f} | {r['trace_s_remembered']:.1f} | "
                f"{f['lower_s_remembered']:.1f} | {r['lower_s_remembered']:.1f} |") in text, name
        assert r["trace_s_remembered"] < f["trace_s_remembered"] and r["lower_s_remembered"] < f["lower_s_remembered"]
    assert "Fewer equations trace and lower faster." in text


@pytest.mark.parametrize("heading, before, after", [
    ("### Carlson's triangular square root", "lowering_time.json", "lowering_time_carlson.json"),
    ("### A kernel's registers", "lowering_time_carlson.json", "lowering_time_segments.json")])
def test_the_later_lowering_times_are_the_stored_runs(heading, before, after):
    """The trace and lowering times of the Carlson section (Potter's root before) and of the registers section
    (Carlson's root before), from lowering_time.py's JSONs, both this CPU with the same options."""
    potter = json.loads((CPU_RESULTS_18 / before).read_text())
    now = json.loads((CPU_RESULTS_18 / after).read_text())
    assert (now["legs"], now["steps"]) == (potter["legs"], potter["steps"]) and set(now["rows"]) == set(potter["rows"])
    text = _benchmarks()
    section = text[text.index(heading):]
    for name, r in now["rows"].items():
        f = potter["rows"][name]
        assert (f"| {name} | {f['trace_s_remembered']:.1f} | {r['trace_s_remembered']:.1f} | "
                f"{f['lower_s_remembered']:.1f} | {r['lower_s_remembered']:.1f} |") in section, name
        if "registers" in heading:
            assert all(r[k] < f[k] + 0.1 for k in ("trace_s_remembered", "lower_s_remembered")), name
    if "registers" in heading:
        assert "each trace and each lowering is within 0.1 s of it or shorter" in " ".join(section.split())


def test_the_lowering_table_is_the_stored_run():
    """benchmarks/README.md's lowering table, from lowering_time.py's JSON of that run on this CPU."""
    run = json.loads((CPU_RESULTS / "lowering_time.json").read_text())
    assert (run["legs"], run["steps"]) == (256, 5) and "jax 0.10.2" in run["banner"]
    text = _benchmarks()
    for name, r in run["rows"].items():
        searched, remembered = r["lower_s_searched"], r["lower_s_remembered"]
        assert (f"| {name} | {r['trace_s_remembered']:.1f} | {searched:.1f} | {remembered:.1f} | "
                f"{searched / remembered:.1f}x | no GPU |") in text, name
    physical = run["rows"]["realistic, inertial + rls-physical"]
    # "showed most of its time in Python's import system": what remembering the search took away
    assert physical["lower_s_searched"] - physical["lower_s_remembered"] > physical["lower_s_searched"] / 2
    assert "showed most of its time in Python's import system" in " ".join(text.split())
    from jaxleg._kernel import _compat
    docstring = " ".join(_compat.remember_no_tt_module.__doc__.split())
    assert (f"took {physical['lower_s_searched']:.0f} s to lower on a 2-core CPU, and takes "
            f"{physical['lower_s_remembered']:.0f} s with this") in docstring
    ratios = [r["lower_s_searched"] / r["lower_s_remembered"] for r in run["rows"].values()]
    changelog = " ".join((ROOT / "CHANGELOG.md").read_text().split())
    assert (f"lower {min(ratios):.1f} to {max(ratios):.1f}x faster (rls-physical's control step in "
            f"{physical['lower_s_remembered']:.0f} s instead of {physical['lower_s_searched']:.0f} s") in changelog


def test_the_command_line_page_s_scenario_table_is_the_scenarios():
    import jaxleg
    text = (ROOT / "docs" / "command-line.md").read_text()
    for name in ("sensor", "realistic"):
        s = jaxleg.scenarios.scenario(name)
        row = next(line for line in text.splitlines() if line.startswith(f"| `{name}` |"))
        assert f"| {s.q_noise:.1e} rad / {s.qd_noise:.1e} rad/s |".replace("e-05", "e-5").replace("e-03", "e-3") in row
        if name == "realistic":
            assert f"| {s.damping:g} N m s/rad, {s.friction:g} N m, {s.sensor_bias:g} N m |" in row


def _panda_dynamics(day: str) -> tuple[dict, dict, dict]:
    """dynamics.py --robot panda's stored output of that day: ({(name, path): batched us}, {name: Pinocchio's us},
    {(name, path): the row's raw fields})."""
    out = (ROOT / "benchmarks" / "results" / day / "dynamics_panda.txt").read_text()
    assert "dtype: float64" in out and "nv 9, nbody 9" in out
    us, pin, rows = {}, {}, {}
    row = r"^(\w+)\s+(\w+)\s+([\d.]+) \[\s*([\d.]+) s\]\s+([\d.]+) \[\s*([\d.]+) s\]\s+pinocchio\s+([\d.]+)"
    for m in re.finditer(row, out, re.M):
        name, path, *fields = m.groups()
        us[name, path], pin[name], rows[name, path] = float(fields[2]), float(fields[4]), fields
    return us, pin, rows


def test_the_panda_dynamics_rows_are_the_stored_run():
    """benchmarks/README.md's Panda table from dynamics.py --robot panda's stored output, and its reading."""
    us, pin, rows = _panda_dynamics("2026-12-23-cpu")
    text = _benchmarks()
    for (name, path), (one, c1, many, c2, theirs) in rows.items():
        assert (f"| {name} | {path} | {float(one):.3g} [{float(c1):.2f}] | {float(many):.3g} [{float(c2):.2f}] | "
                f"{float(theirs):.3g} |") in text, (name, path)
    assert set(us) == {("mass_matrix", "recursive"), ("mass_matrix", "jacfwd"), ("inverse_dynamics", "recursive"),
                       ("inverse_dynamics", "lagrangian"), ("inertial_regressor", "recursive"),
                       ("inertial_regressor", "jacfwd")}
    ours = {name: us[name, "recursive"] / pin[name] for name in pin}
    assert all(0.25 <= r <= 0.42 for r in ours.values()), ours  # "less than Pinocchio's ... about a third"
    before, pin_before, _ = _panda_dynamics("2026-12-22-cpu")
    rises = [pin[name] / pin_before[name] for name in pin]
    assert 1.5 <= min(rises) and max(rises) <= 2.15  # "1.5 to 2.1x those of the day before's run"
    assert us["inertial_regressor", "jacfwd"] / us["inertial_regressor", "recursive"] > 3  # "several times faster"
    assert us["mass_matrix", "jacfwd"] > us["mass_matrix", "recursive"]  # "faster than its derivative in qdd"
    assert 100 <= us["inverse_dynamics", "lagrangian"] / us["inverse_dynamics", "recursive"] < 1000  # "hundreds"
    flat = " ".join(text.split())
    names = ("mass_matrix", "inverse_dynamics", "inertial_regressor")
    listed = lambda xs: f"{xs[0]:.3g}, {xs[1]:.3g} and {xs[2]:.3g}"
    for claim in ("Batched, each of the three costs less than Pinocchio's a call from Python",
                  f"the day before's run, {listed([pin_before[n] for n in names])} us",
                  "The recursive regressor is several times faster",
                  "the Lagrangian reference torque costs hundreds of times the recursive one",
                  f"the batched recursive forms took {listed([before[n, 'recursive'] for n in names])} us"):
        assert claim in flat, claim


def test_the_memory_map_bound_the_docs_name_is_the_suite_s():
    import conftest
    bound = f"{conftest.MAX_MAPS:,}".replace(",", " ")
    assert f"once a worker holds {bound} maps" in " ".join((ROOT / "docs" / "dynamics.md").read_text().split())
    assert f"once they hold {bound} memory maps" in " ".join((ROOT / "CHANGELOG.md").read_text().split())


def test_the_h100_before_and_after_rows_are_the_stored_pair():
    """benchmarks/README.md's before/after table of the scalar dynamics on one H100, from that call's log."""
    log = (ROOT / "benchmarks" / "results" / "2026-12-23-h100" / "pair.log").read_text()
    assert "NVIDIA H100 80GB HBM3" in log
    runs = {}
    for robot, code, body in re.findall(r"== (\w+) (old|new) code from \S+\n(.*?)(?=\n==|\Z)", log, re.S):
        speed, compile_s = re.search(r"throughput ([0-9.e+]+) leg plant steps/s, compile ([0-9.]+) s", body).groups()
        converged = int(re.search(r"converged fraction .*?\((\d+) of 65536 legs\)", body).group(1))
        runs[robot, code] = float(speed), compile_s, converged, int(re.search(r"diverged legs +(\d+)", body).group(1))
    assert set(runs) == {(r, c) for r in ("panda", "ur5_robot") for c in ("old", "new")}
    flat, spaced = " ".join(_benchmarks().split()), lambda n: f"{int(n):,}".replace(",", " ")
    for robot, name in (("panda", "Panda"), ("ur5_robot", "UR5")):
        (s0, c0, _, _), (s1, c1, _, _) = runs[robot, "old"], runs[robot, "new"]
        assert (f"| {name} | {_short(s0, '.3g')} ({c0}) | {_short(s1, '.3g')} ({c1}) | {s1 / s0:.2f}x |"
                in _benchmarks()), name
    (_, c0, conv0, div0), (_, c1, conv1, div1) = runs["panda", "old"], runs["panda", "new"]
    assert (f"the Panda's converged {conv0} and {conv1} of 65 536 arms, diverged {spaced(div0)} and "
            f"{spaced(div1)}") in flat
    assert runs["ur5_robot", "old"][2:] == runs["ur5_robot", "new"][2:] == (0, 0)  # "the UR5's none and none"
    assert 1.15 <= float(c1) / float(c0) <= 1.35  # "a quarter longer to compile"
    ratio = lambda robot: runs[robot, "new"][0] / runs[robot, "old"][0]
    assert (f"On one H100 the Panda's loop ran {ratio('panda'):.2f}x and the UR5's {ratio('ur5_robot'):.2f}x faster"
            in " ".join((ROOT / "CHANGELOG.md").read_text().split()))


def _robot_parts(name: str) -> dict:
    """robot_parts.py's stored output: {part: us per arm}, and the mass matrix's two ways as (us, compiled,
    traced)."""
    out = (ROOT / "benchmarks" / "results" / "2026-12-23-cpu" / f"{name}.txt").read_text()
    assert "panda: nv 9, nbody 9, 51 base parameters, 1024 arms vmapped" in out and "dtype: float32" in out
    parts = {m[0].strip(): float(m[1]) for m in re.findall(r"^([\w ,()-]+?)\s+([\d.]+) us per arm$", out, re.M)}
    ways = {m[0]: (float(m[1]), int(m[2]), int(m[3])) for m in re.findall(
        r"^mass matrix, (once|fusion alone)\s+([\d.]+) us per arm, (\d+) multiplies and adds compiled for the (\d+)",
        out, re.M)}
    return {"parts": parts, "ways": ways}


def test_the_robot_loop_section_is_the_stored_runs():
    """benchmarks/README.md's "A robot's loop on this CPU": the laptop pairs, the parts table and its reading."""
    results = ROOT / "benchmarks" / "results" / "2026-12-23-cpu"
    laptop = {name: json.loads((results / f"{name}.json").read_text()) for name in (
        "laptop_panda", "laptop_panda_before", "laptop_leg", "laptop_leg_before")}
    text = _benchmarks()
    flat = " ".join(text.split())
    cell = lambda run: (f"{_short(run['montecarlo_steps_per_s'], '.3g')} against "
                        f"{_short(run['rollout_steps_per_s'], '.3g')}: {run['ratio']:.2f}x")
    for row, name in (("Panda (9 joints, 51 base parameters)", "laptop_panda"), ("the paper's leg", "laptop_leg")):
        assert f"| {row} | {cell(laptop[name + '_before'])} | {cell(laptop[name])} |" in text, row
    speed = lambda name: laptop[name]["montecarlo_steps_per_s"]
    assert f"The Panda's loop runs {speed('laptop_panda') / speed('laptop_panda_before'):.1f}x faster" in flat
    assert 0.9 < speed("laptop_leg") / speed("laptop_leg_before") < 1.1  # "the leg's is unchanged"
    rollouts = [laptop[n]["rollout_steps_per_s"] for n in ("laptop_leg", "laptop_leg_before")]
    assert f"legs, {max(rollouts) / min(rollouts):.1f}x apart in its two runs" in flat
    after, before = _robot_parts("robot_parts"), _robot_parts("robot_parts_before")
    rows = {"RK4 plant step": "RK4 plant step", "forward dynamics": "forward dynamics",
            "regressor (base parameters)": "regressor (base)", "model torque": "model torque"}
    for row, part in rows.items():
        assert (f"| {row} | " in text and f"| {before['parts'][part]:.3g} | {after['parts'][part]:.3g} |"
                in text), row
    columns, whole = after["parts"]["rls-sqrt update, columns"], after["parts"]["rls-sqrt update, whole"]
    assert f"| 1 a control step | | {columns:.3g} |" in text and f"| 1 a control step | | {whole:.3g} |" in text
    assert not any(p.startswith("rls-sqrt") for p in before["parts"])  # "before: the only form" (no form argument)
    (us1, c1, t1), (us0, c0, t0) = after["ways"]["once"], after["ways"]["fusion alone"]
    assert t1 == t0
    spaced = lambda n: f"{n:,}".replace(",", " ")
    assert (f"compiles {spaced(c0)} multiplies and adds for the {spaced(t0)} its trace has ({c0 / t0:.2f}x) and "
            f"takes {us0:.3g} us an arm, against {spaced(c1)} ({c1 / t1:.2f}x) and {us1:.3g} us") in flat
    assert f"costs {columns / whole:.1f}x Potter's" in flat
    rollout = laptop["laptop_panda"]["rollout_steps_per_s"]
    core = 2 / rollout * 1e6  # us of core time a step on 2 threads
    assert (f"at {_short(rollout, '.3g')} steps/s on 2 threads `mujoco.rollout` spends {core:.1f} us of core time a "
            f"step, so 3x leaves the loop {core / 3:.1f} us a plant step") in flat
    plant = after["parts"]["RK4 plant step"]
    assert f"its plant step alone takes {plant:.3g} and its square-root update {whole / 10:.3g}" in flat
    changelog = " ".join((ROOT / "CHANGELOG.md").read_text().split())
    assert (f"A robot's loop on a CPU is {speed('laptop_panda') / speed('laptop_panda_before'):.1f}x faster "
            f"(`montecarlo --robot panda.urdf`, 1 024 arms, 2 s, float32: {laptop['laptop_panda']['ratio']:.2f}x "
            f"`mujoco.rollout` on the same arms, {laptop['laptop_panda_before']['ratio']:.2f}x before") in changelog
    assert f"the Panda's mass matrix compiled to {c0 / t0:.1f} times the operations it has" in changelog


def _laptop_pairs(folder: Path, pairs: int) -> tuple[list, list]:
    """The laptop.py --robot runs of a change ("new") and its parent ("old"), pairs of each, checked to be the
    Panda command's defaults, each side the best of its two runs, each from its own jaxleg."""
    new, old = ([json.loads((folder / f"laptop_panda_{k}_{i}.json").read_text()) for i in range(1, pairs + 1)]
                for k in ("new", "old"))
    for run in new + old:
        assert (run["robot"], run["legs"], run["duration_s"], run["dtype"], run["repeat"], run["rollout_finite"]) == (
            "panda.urdf", 1024, 2.0, "float32", 2, 1024)
        assert run["montecarlo_steps_per_s"] == max(run["montecarlo_runs_steps_per_s"])
    assert {r["jaxleg_path"] for r in new}.isdisjoint({r["jaxleg_path"] for r in old})
    return new, old


def _pair_sentences(new: list, old: list, flat: str) -> tuple:
    """The gain of laptop pairs (new over old, all runs' best rates) and the formatter of their ratios, their
    command and ratio sentences asserted in flat."""
    rate = lambda rs: ", ".join(_short(r["montecarlo_steps_per_s"], ".3g") for r in rs)  # noqa: E731
    ratios = lambda rs: ", ".join(f"{r['ratio']:.2f}x" for r in rs)  # noqa: E731
    gain = sum(r["montecarlo_steps_per_s"] for r in new) / sum(r["montecarlo_steps_per_s"] for r in old)
    assert gain > 1 and f"the command {rate(new)} against {rate(old)} ({gain:.2f}x in all)" in flat
    assert f"the ratios {ratios(new)} against {ratios(old)}" in flat
    return gain, ratios


def test_the_column_transport_pairs_are_the_stored_runs():
    """The column-transport paragraph and the targets table's Panda row of 2026-12-24 (HISTORY.md): four laptop.py
    pairs of the change and its parent (each from its own jaxleg), every figure, the mean gain, the rollout's spread
    and how many runs reach 3x, from the JSON each wrote; and the leg's pair."""
    folder = ROOT / "benchmarks" / "results" / "2026-12-24-cpu" / "transport"
    new, old = _laptop_pairs(folder, 4)
    flat = " ".join(_benchmarks().split())  # HISTORY.md since 2026-12-25
    gain, ratios = _pair_sentences(new, old, flat)
    rollout = [r["rollout_steps_per_s"] for r in new + old]
    assert (f"moved between {_short(min(rollout), '.3g')} and {_short(max(rollout), '.3g')} from run to run"
            in flat)
    held = sum(r["ratio"] >= 3 for r in new)
    assert held == 1 and "The Panda's 3x holds in one run of four." in flat
    assert f"| {ratios(new)} in four `laptop.py --robot` runs" in flat
    assert f"before it {ratios(old)}, interleaved" in flat
    assert "| not met (one run of four) |" in flat
    leg = {k: json.loads((folder / f"laptop_leg_{k}_1.json").read_text()) for k in ("new", "old")}
    assert leg["new"]["robot"] is None and leg["new"]["legs"] == 1024
    assert (f"{_short(leg['new']['montecarlo_steps_per_s'], '.3g')} against "
            f"{_short(leg['old']['montecarlo_steps_per_s'], '.3g')} ({leg['new']['ratio']:.2f}x against "
            f"{leg['old']['ratio']:.2f}x)") in flat
    changelog = " ".join((ROOT / "CHANGELOG.md").read_text().split())
    assert f"the Panda's Monte Carlo {gain:.2f}x faster in four interleaved `laptop.py --robot` pairs" in changelog



def test_the_scan_statistics_pairs_are_the_stored_runs():
    """benchmarks/README.md's paragraph on each step's statistics taken in the scan and the targets table's Panda
    row: three laptop.py pairs of the change and its parent (each from its own jaxleg), the temporaries each
    compiled (program_memory.py), every figure, the gain, the rollout's spread and how many runs reach 3x."""
    folder = ROOT / "benchmarks" / "results" / "2026-12-25-cpu" / "scan_stats"
    new, old = _laptop_pairs(folder, 3)
    memory = {k: json.loads((folder / f"program_memory_{k}.json").read_text()) for k in ("new", "old")}
    assert memory["new"]["jaxleg_path"] != memory["old"]["jaxleg_path"]
    temps = {}
    for k, m in memory.items():
        assert "--legs 1024 --duration 2.0 --dtype float32 --robot" in m["command"] and "2 device(s)" in m["banner"]
        temps[k] = next(p["temp_bytes"] for p in m["programs"] if p["name"] == "segment 200") / 2 ** 20
    flat = " ".join((ROOT / "benchmarks" / "README.md").read_text().split())
    assert f"{temps['new']:.1f} MiB against {round(temps['old'], -2):,.0f} MiB".replace(",", " ") in flat
    gain, ratios = _pair_sentences(new, old, flat)
    rollout = [r["rollout_steps_per_s"] for r in new + old]
    assert f"moved between {_short(min(rollout), '.2g')} and {_short(max(rollout), '.2g')}." in flat
    held = sum(r["ratio"] >= 3 for r in new)
    assert held == 2 and "3x holds in two runs of three." in flat
    assert f"| {ratios(new)} in three `laptop.py --robot` runs" in flat
    assert f"before it {ratios(old)}, interleaved" in flat and "| not met (two runs of three) |" in flat
    changelog = " ".join((ROOT / "CHANGELOG.md").read_text().split())
    assert (f"the Panda's Monte Carlo {gain:.2f}x faster in three interleaved `laptop.py --robot` pairs "
            f"({ratios(new)} `mujoco.rollout`") in changelog
    assert f"{temps['new']:.1f} MiB of temporaries a device against {round(temps['old'], -2):,.0f}".replace(
        ",", " ") in changelog

def test_the_xla_defaults_section_is_the_stored_runs():
    """benchmarks/README.md's "The Monte Carlo on XLA's defaults": emitters.py's table and its
    compile sentence, the laptop pairs and the directions the prose and the library's choice rest on."""
    results = ROOT / "benchmarks" / "results" / "2026-12-24-cpu"
    text = _benchmarks()
    flat = " ".join(text.split())
    emitters = json.loads((results / "emitters.json").read_text())
    assert emitters["devices"] == 2 and emitters["arms"] == 1024 and "jax 0.10.2" in emitters["banner"]
    cell = lambda r: (f"{r['us_min']:.3f} / {r['us_p25']:.3f} / {r['us_median']:.3f}, compile "  # noqa: E731
                      f"{r['compile_s']:.1f} s")
    for row, name in (("the leg", "leg"), ("the Panda", "panda")):
        old, new = (emitters["robots"][name][k] for k in ("compiler_options()", "XLA defaults"))
        assert f"| {row} | {cell(old)} | {cell(new)} |" in text, row
        assert new["compile_s"] < old["compile_s"]  # "compile it faster" (docs/command-line.md)
    leg, panda = emitters["robots"]["leg"], emitters["robots"]["panda"]
    assert leg["XLA defaults"]["us_median"] < 1.05 * leg["compiler_options()"]["us_median"]  # "as fast or faster"
    assert panda["XLA defaults"]["us_median"] < 0.9 * panda["compiler_options()"]["us_median"]  # "faster"
    simulate = json.loads((results / "emitters_simulate.json").read_text())["simulate_compile_s"]
    older, default = simulate["compiler_options()"][0], simulate["XLA defaults"][0]
    assert older < default and f"`rollout`: {older:.1f} s against {default:.1f}" in flat
    laptop = {n: json.loads((results / f"{n}.json").read_text()) for n in (
        "laptop_panda", "laptop_panda_before", "laptop_leg", "laptop_leg_before")}
    pair = lambda r: (f"{_short(r['montecarlo_steps_per_s'], '.3g')} against "  # noqa: E731
                      f"{_short(r['rollout_steps_per_s'], '.3g')} ({r['ratio']:.2f}x)")
    for robot, name in (("the Panda", "laptop_panda"), ("the leg", "laptop_leg")):
        assert f"{robot} {pair(laptop[name + '_before'])}, then {pair(laptop[name])}" in flat, robot
        assert laptop[name]["montecarlo_steps_per_s"] > laptop[name + "_before"]["montecarlo_steps_per_s"]
    assert laptop["laptop_panda"]["ratio"] < 3 and "The Panda's 3x is not met." in flat
    assert f"{laptop['laptop_panda']['ratio']:.2f}x on 2026-12-24" in flat  # the targets table
    latest = json.loads((results / "laptop_panda_potter.json").read_text())
    assert (latest["robot"], latest["legs"], latest["duration_s"], latest["dtype"]) == ("panda.urdf", 1024, 2.0,
                                                                                         "float32")
    assert latest["jaxleg_path"].endswith("jaxleg") and latest["rollout_finite"] == 1024 and latest["ratio"] < 3
    assert f"the Panda {pair(latest)}" in flat and f"{latest['ratio']:.2f}x on the latest code" in flat
    best = json.loads((results / "laptop_panda_best2.json").read_text())  # each side the best of --repeat 2
    assert (best["robot"], best["legs"], best["duration_s"], best["dtype"], best["repeat"], best["rollout_finite"]) == (
        "panda.urdf", 1024, 2.0, "float32", 2, 1024) and best["jaxleg_path"].endswith("jaxleg")
    assert best["montecarlo_steps_per_s"] == max(best["montecarlo_runs_steps_per_s"]) and best[
        "rollout_steps_per_s"] == max(best["rollout_runs_steps_per_s"]) and best["ratio"] < 3
    runs = lambda key: ", ".join(_short(r, ".3g") for r in best[key])  # noqa: E731
    assert (f"{_short(best['montecarlo_steps_per_s'], '.3g')} (of {runs('montecarlo_runs_steps_per_s')}) against "
            f"{_short(best['rollout_steps_per_s'], '.3g')} (of {runs('rollout_runs_steps_per_s')}), "
            f"{best['ratio']:.2f}x") in flat
    assert f"{best['ratio']:.2f}x each side the best of two" in flat
    changelog = " ".join((ROOT / "CHANGELOG.md").read_text().split())
    assert f"On the Panda, {best['ratio']:.2f}x (`benchmarks/README.md`)" in changelog


def test_the_leg_s_laptop_row_is_the_stored_run():
    """benchmarks/README.md's targets row of the command's defaults on the leg, from that run's laptop.json."""
    run = json.loads((CPU_RESULTS_23 / "laptop_leg_tree.json").read_text())
    assert run["legs"] == 1024 and run["duration_s"] == 2.0 and run["dtype"] == "float32" and run["robot"] is None
    row = next(line for line in (ROOT / "benchmarks" / "README.md").read_text().splitlines()
               if line.startswith("| the same on the command's defaults"))
    assert f"| {run['ratio']:.2f}x (`laptop.py`, 2026-12-23, the leg on its tree" in row and row.endswith("| met |")
    assert run["ratio"] >= 3
