"""The sensitivity study: one factor at a time around the ``realistic`` baseline, each cell a Monte Carlo.

The baseline is the paper's strategy under the ``realistic`` scenario: computed torque
with the 5 CoM parameters, square-root RLS without forgetting, the default multi-sine,
velocity-difference accelerations, encoder-grade noise (1e-4 rad, 1e-3 rad/s), masses
+-10 %, inertias +-20 %, joint damping, Coulomb friction and a torque-sensor bias.
Each cell changes one factor (``SENSITIVITY``) and reports, over all its legs, the
converged fraction with its 95 % Wilson interval, the median convergence time and the
median and p95 CoM-distance errors per link in mm. ``benchmarks/sensitivity.py`` runs it
on a GPU, notebook 05 CPU-sized.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple


from jaxleg import _estimators, _monte_carlo, _scenarios, _trajectories
from jaxleg._closed_loop import LoopConfig, LoopSettings
from jaxleg._params import LegParams
from jaxleg._plant import PlantEffects


class Cell(NamedTuple):
    """One Monte Carlo of the study: the factor it varies, its level, and what differs from the baseline."""

    factor: str
    level: str
    changes: dict  # of: q_noise (rad; qd_noise is 10x), trajectory ("multisine", "quintic", "tuned"), accel,
    #                     forgetting, params, controller, estimator, friction_columns


def _strategies() -> list[Cell]:
    cells = []
    for fc in (False, True):
        for name, (params, controller, estimator) in {
                "com + rls-sqrt": ("com", "ctc", "rls-sqrt"),
                "inertial + rls-physical": ("inertial", "ctc", "rls-physical"),
                "slotine-li + composite": ("com", "slotine-li", "composite")}.items():
            cells.append(Cell("strategy", name + (", friction columns" if fc else ""),
                              dict(params=params, controller=controller, estimator=estimator, friction_columns=fc)))
    return cells


SENSITIVITY = (
    [Cell("noise", f"{q:g} rad, {10 * q:g} rad/s", dict(q_noise=q)) for q in (0.0, 1e-5, 1e-4, 1e-3)]
    + [Cell("excitation", level, dict(trajectory=level)) for level in ("quintic", "multisine", "tuned")]
    + [Cell("acceleration", level, dict(accel=level)) for level in ("true", "difference", "filtered")]
    + [Cell("forgetting", f"{lam:g}", dict(forgetting=lam)) for lam in (1.0, 0.999, 0.99)]
    + _strategies())
BASELINE = dict(q_noise=1e-4, trajectory="multisine", accel="difference", forgetting=1.0, params="com",
                controller="ctc", estimator="rls-sqrt", friction_columns=False)


class StudySetup(NamedTuple):
    """What every cell shares."""

    p_nom: LegParams
    legs: int
    duration: float  # s, a multiple of the control period
    tuned: _trajectories.MultiSine | None  # the "tuned" excitation (None: that cell is skipped)
    seed: int = 0
    tol: float = 0.05
    hold_s: float = _monte_carlo.DEFAULT_HOLD_S
    chunk: int = 0  # legs per chunk; 0: all legs in one chunk
    kernel: str = "auto"  # MonteCarloConfig.kernel


def cell_config(cell: Cell, setup: StudySetup) -> tuple[_monte_carlo.MonteCarloConfig, object, LoopSettings]:
    """The Monte Carlo configuration, reference and settings of one cell."""
    values = {**BASELINE, **cell.changes}
    realistic = _scenarios.scenario("realistic")
    dtype = setup.p_nom.mass.dtype
    control_dt = LoopConfig().control_dt
    n_steps = int(round(setup.duration / control_dt))
    loop = LoopConfig(params=values["params"], controller=values["controller"], estimator=values["estimator"],
                      accel=values["accel"], n_steps=n_steps, friction_columns=values["friction_columns"])
    reference = {"multisine": lambda: _trajectories.default_multisine(dtype=dtype),
                 "quintic": lambda: _trajectories.default_quintic(setup.duration, dtype=dtype),
                 "tuned": lambda: setup.tuned}[values["trajectory"]]()
    effects = PlantEffects.none(dtype, damping=realistic.damping, friction=realistic.friction,
                                sensor_bias=realistic.sensor_bias)
    settings = LoopSettings.default(dtype, p0=_estimators.DEFAULT_P0[values["estimator"]],
                                    forgetting=values["forgetting"], q_noise=values["q_noise"],
                                    qd_noise=10 * values["q_noise"], effects=effects)
    config = _monte_carlo.MonteCarloConfig.make(
        loop, legs=setup.legs, spread=0.2, tol=setup.tol, chunk=setup.chunk or setup.legs, seed=setup.seed,
        mass_spread=realistic.mass_spread, inertia_spread=realistic.inertia_spread,
        hold=int(round(setup.hold_s / control_dt)), kernel=setup.kernel, scenario="realistic" if not cell.changes else
        "realistic, " + cell.factor + " " + cell.level)
    return config, reference, settings


def run_cell(cell: Cell, setup: StudySetup, out: Path, *, progress: bool = False) -> dict:
    """One cell's Monte Carlo in folder out; its row of the study's table (every number over all legs)."""
    config, reference, settings = cell_config(cell, setup)
    stats, timing = _monte_carlo.run_monte_carlo(config, setup.p_nom, reference, settings, out, progress=progress)
    summary = _monte_carlo.summarise(stats, config, settings, timing, {})
    com = summary["com_distance_error_mm"]
    return {"factor": cell.factor, "level": cell.level, "legs": summary["legs"],
            "converged_fraction": summary["converged_fraction"], "converged_ci95": summary["converged_ci95"],
            "convergence_time_p50_s": summary["convergence_time_s"]["p50"],
            "convergence_time_p50_ci95": summary["convergence_time_s"]["p50_ci95"],
            "com_error_mm_p50": [com["upper"]["p50"], com["lower"]["p50"]],
            "com_error_mm_p95": [com["upper"]["p95"], com["lower"]["p95"]],
            "final_rel_error_p50": summary["final_rel_error"]["p50"], "truth": summary["truth"],
            "tracking_rms_p50": summary["tracking_rms"]["p50"], "diverged": summary["diverged"],
            "compile_s": timing["compile_s"], "run_s": timing["run_s"]}


def format_row(row: dict) -> str:
    """A markdown table row: factor, level, converged [95 %], t50, CoM error p50 and p95 (upper / lower, mm)."""
    fmt = lambda x, f=".3g": "never" if x is None else format(x, f)
    lo, hi = row["converged_ci95"]
    pair = lambda xs: " / ".join(fmt(x, ".2g") for x in xs)
    return (f"| {row['factor']} | {row['level']} | {row['converged_fraction']:.3f} [{lo:.3f}, {hi:.3f}] | "
            f"{fmt(row['convergence_time_p50_s'], '.2f')} | {pair(row['com_error_mm_p50'])} | "
            f"{pair(row['com_error_mm_p95'])} | {fmt(row['final_rel_error_p50'], '.2g')} | {row['diverged']} |")


def reading(rows: list[dict]) -> dict[str, bool]:
    """The study's reading (docs/statistics.md, notebook 05) as checks: {statement: whether rows bear it out}.

    rows: one per cell of ``SENSITIVITY`` (``run_sensitivity_cell``'s dicts, or sensitivity.json's "rows"),
    whatever their size: notebook 05 asserts every statement on its CPU-sized rows, tests/test_docs.py on the
    GPU table's.
    """
    cell = {(r["factor"], r["level"]): r for r in rows}
    base = cell[("strategy", "com + rls-sqrt")]
    upper = lambda key: cell[key]["com_error_mm_p50"][0]  # the upper link's CoM-distance error p50, mm
    noise = lambda level: upper(("noise", level))
    strategy = lambda name: cell[("strategy", name)]
    fixed = strategy("com + rls-sqrt, friction columns")
    physical = "inertial + rls-physical"
    return {
        "the paper's strategy converges on no leg; its truth is the best 5-parameter fit":
            base["converged_fraction"] == 0.0 and base["truth"] == "best 5-parameter fit",
        "its CoM distances end centimetres off (upper link > 10 mm)": upper(("strategy", "com + rls-sqrt")) > 10.0,
        "without noise the CoM error is within 25 % of the one at 1e-4 rad":
            abs(noise("0 rad, 0 rad/s") / noise("0.0001 rad, 0.001 rad/s") - 1) < 0.25,
        "1e-3 rad makes it more than 1.5x worse":
            noise("0.001 rad, 0.01 rad/s") > 1.5 * noise("0.0001 rad, 0.001 rad/s"),
        "the quintic ends further off than the multi-sine":
            upper(("excitation", "quintic")) > upper(("excitation", "multisine")),
        "forgetting 0.99 makes it worse": upper(("forgetting", "0.99")) > upper(("forgetting", "1")),
        "friction columns never lower a strategy's converged fraction and always lower its CoM error": all(
            strategy(name + ", friction columns")["converged_fraction"] >= strategy(name)["converged_fraction"]
            and strategy(name + ", friction columns")["com_error_mm_p50"][0] < strategy(name)["com_error_mm_p50"][0]
            for name in ("com + rls-sqrt", physical, "slotine-li + composite")),
        "with friction columns the paper's RLS converges on part of the legs, its CoM error less than half":
            0 < fixed["converged_fraction"] < 1
            and upper(("strategy", "com + rls-sqrt")) > 2 * fixed["com_error_mm_p50"][0],
        "the velocity difference ends closer than the filtered acceleration":
            cell[("acceleration", "difference")]["final_rel_error_p50"]
            < cell[("acceleration", "filtered")]["final_rel_error_p50"],
        "the physically consistent estimator converges on every leg, with and without friction columns":
            all(strategy(name)["converged_fraction"] == 1.0 for name in (physical, physical + ", friction columns")),
        "the physically consistent estimator converges faster with friction columns":
            (strategy(physical + ", friction columns")["convergence_time_p50_s"]
             < strategy(physical)["convergence_time_p50_s"]),
        "slotine-li + composite with friction columns converges on fewer than half the legs":
            strategy("slotine-li + composite, friction columns")["converged_fraction"] < 0.5,
        "both CoM distances stay more than 5 mm off in every cell": all(
            min(r["com_error_mm_p50"][link] for r in rows if r["com_error_mm_p50"][link] is not None) > 5.0
            for link in (0, 1)),
        "no leg diverged": all(r["diverged"] == 0 for r in rows),
    }


TABLE_HEADER = ("| factor | level | converged [95 %] | median t s | CoM error p50 mm (upper / lower) | "
                "CoM error p95 mm | final rel. error p50 | diverged |\n|---|---|---|---|---|---|---|---|")


def tune_excitation(setup: StudySetup, *, legs: int = 8, duration: float = 1.0, iters: int = 20,
                    loss: str = "error", progress: bool = False) -> _trajectories.MultiSine:
    """The default multi-sine tuned by ``jaxleg.tune`` (Adam) for the baseline, on legs of its own.

    ``loss="error"``: through the baseline's closed loop (the realistic scenario), on
    ``legs`` training legs of seed ``setup.seed + 100`` (disjoint from the study's) and
    episodes of ``duration`` s; ``"information"``: the information-based design (no
    simulation, minutes less on a CPU). Only the multi-sine's coefficients are kept: the
    cells vary the excitation alone.
    """
    from jaxleg import _tuning
    config, _, settings = cell_config(Cell("excitation", "multisine", {}), setup)
    realistic = _scenarios.scenario("realistic")
    train = _tuning.TuneConfig(loop=config.loop._replace(n_steps=int(round(duration / config.loop.control_dt))),
                               loss=loss)
    legs_, keys = _tuning.training_legs(setup.p_nom, legs, config.spread, setup.seed + 100,
                                        mass_spread=realistic.mass_spread, inertia_spread=realistic.inertia_spread)
    start = _trajectories.default_multisine(dtype=setup.p_nom.mass.dtype)
    result = _tuning.tune(train, setup.p_nom, start, settings, legs_, keys, iters=iters, progress=progress)
    return result.reference
