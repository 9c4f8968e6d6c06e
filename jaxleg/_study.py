"""The sensitivity study: one factor at a time around the ``realistic`` baseline, each cell a Monte Carlo.

The baseline is the paper's strategy under the ``realistic`` scenario (its values and their
sources: ``jaxleg._scenarios``): computed torque with the 5 CoM parameters, square-root RLS
without forgetting, the default multi-sine, velocity-difference accelerations. Each cell changes
one factor (``SENSITIVITY``): each plant effect alone and all three together from 0 to 2x its
realistic value, position and velocity noise apart, the tolerance, the mass spread, the
well-determined cutoff, the duration, the excitation, the acceleration source, forgetting and the
strategy. Every row is over all its legs: the converged fraction on the well-determined
directions and on all identifiable ones, each with its 95 % Wilson interval, the median
convergence time, the final error at the last instant and averaged over the last excitation
period, the first-moment errors (what the torques identify), the CoM-distance errors at the
nominal masses and the mass floor beside them. ``benchmarks/sensitivity.py`` runs it,
notebook 05 CPU-sized.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

from jaxleg import _estimators, montecarlo, _scenarios, _trajectories
from jaxleg._dims import LEG
from jaxleg._loop_config import LoopConfig, LoopSettings
from jaxleg._identifiable import DEFAULT_CUTOFF
from jaxleg._params import LegParams
from jaxleg._plant import PlantEffects

REALISTIC = _scenarios.scenario("realistic")
EFFECT_SCALES = (0.0, 0.1, 0.25, 0.5, 1.0, 2.0)  # times the realistic value
EFFECTS = {"Coulomb friction": ("friction", "N m"), "viscous damping": ("damping", "N m s/rad"),
           "torque bias": ("sensor_bias", "N m")}


class Cell(NamedTuple):
    """One Monte Carlo of the study: the factor it varies, its level, and what differs from the baseline."""

    factor: str
    level: str
    changes: dict  # keys of BASELINE: q_noise (rad), qd_noise (rad/s), trajectory ("multisine", "quintic",
    #                "tuned"), accel, forgetting, params, controller, estimator, friction_columns, friction,
    #                damping, sensor_bias (each x its realistic value), mass_spread, tol, cutoff, duration (s)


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


def _effects() -> list[Cell]:
    cells = []
    for factor, (field, unit) in EFFECTS.items():
        value = getattr(REALISTIC, field)
        cells += [Cell(factor, f"{x:g}x ({x * value:.3g} {unit})", {field: x}) for x in EFFECT_SCALES]
    return cells + [Cell("all three effects", f"{x:g}x", dict(friction=x, damping=x, sensor_bias=x))
                    for x in EFFECT_SCALES]


SENSITIVITY = (
    _effects()
    + [Cell("position noise", f"{q:.2g} rad", dict(q_noise=q)) for q in (0.0, REALISTIC.q_noise, 1e-4, 1e-3)]
    + [Cell("velocity noise", f"{v:.2g} rad/s", dict(qd_noise=v))
       for v in (0.0, REALISTIC.qd_noise, 3e-3, 5e-3, 1e-2, 1e-1)]
    + [Cell("tolerance", f"{tol:g}", dict(tol=tol)) for tol in (0.01, 0.02, 0.05, 0.1, 0.2, 0.3, 0.5)]
    + [Cell("mass spread", f"{m:.0%}", dict(mass_spread=m)) for m in (0.0, 0.03, 0.05, 0.1)]
    + [Cell("cutoff", f"{c:g}", dict(cutoff=c)) for c in (0.001, 0.003, 0.01, 0.03, 0.1)]
    + [Cell("duration", f"{d:g} s", dict(duration=d)) for d in (5.0, 10.0, 20.0)]
    + [Cell("excitation", level, dict(trajectory=level)) for level in ("quintic", "multisine", "tuned")]
    + [Cell("acceleration", level, dict(accel=level)) for level in ("true", "difference", "filtered")]
    + [Cell("acceleration, no plant effects", level, dict(accel=level, friction=0.0, damping=0.0, sensor_bias=0.0))
       for level in ("true", "difference")]
    + [Cell("forgetting", f"{lam:g}", dict(forgetting=lam)) for lam in (1.0, 0.999, 0.99)]
    + _strategies())
BASELINE = dict(q_noise=REALISTIC.q_noise, qd_noise=REALISTIC.qd_noise, trajectory="multisine",
                accel=REALISTIC.accel, forgetting=1.0, params="com", controller="ctc", estimator="rls-sqrt",
                friction_columns=False, friction=1.0, damping=1.0, sensor_bias=1.0,
                mass_spread=REALISTIC.mass_spread, tol=None, cutoff=DEFAULT_CUTOFF, duration=None)


class StudySetup(NamedTuple):
    """What every cell shares."""

    p_nom: LegParams
    legs: int
    duration: float  # s, a multiple of the control period (a "duration" cell overrides it)
    tuned: _trajectories.MultiSine | None  # the "tuned" excitation (None: that cell is skipped)
    seed: int = 0
    tol: float = 0.05  # (a "tolerance" cell overrides it)
    hold_s: float = montecarlo.DEFAULT_HOLD_S
    chunk: int = 0  # legs per chunk; 0: all legs in one chunk
    kernel: str = "auto"  # MonteCarloConfig.kernel


def cell_values(cell: Cell, setup: StudySetup) -> dict:
    """Every value the cell's run is made of: BASELINE, the setup's tolerance and duration, the cell's changes.

    Two cells with equal values are the same Monte Carlo (``benchmarks/sensitivity.py`` runs it once).
    """
    return {**BASELINE, "tol": setup.tol, "duration": setup.duration, **cell.changes}


def cell_config(cell: Cell, setup: StudySetup) -> tuple[montecarlo.MonteCarloConfig, object, LoopSettings]:
    """The Monte Carlo configuration, reference and settings of one cell."""
    values = cell_values(cell, setup)
    dtype = setup.p_nom.mass.dtype
    control_dt = LoopConfig().control_dt
    duration = values["duration"]
    n_steps = int(round(duration / control_dt))
    loop = LoopConfig(params=values["params"], controller=values["controller"], estimator=values["estimator"],
                      accel=values["accel"], n_steps=n_steps, friction_columns=values["friction_columns"])
    reference = {"multisine": lambda: _trajectories.default_multisine(dtype=dtype),
                 "quintic": lambda: _trajectories.default_quintic(duration, dtype=dtype),
                 "tuned": lambda: setup.tuned}[values["trajectory"]]()
    effects = PlantEffects.none(dtype, **{field: values[field] * getattr(REALISTIC, field)
                                          for field, _ in EFFECTS.values()})
    settings = LoopSettings.default(dtype, p0=_estimators.DEFAULT_P0[values["estimator"]],
                                    forgetting=values["forgetting"], q_noise=values["q_noise"],
                                    qd_noise=values["qd_noise"], effects=effects)
    config = montecarlo.MonteCarloConfig.make(
        loop, legs=setup.legs, spread=0.2, tol=values["tol"], chunk=setup.chunk or setup.legs, seed=setup.seed,
        mass_spread=values["mass_spread"], inertia_spread=REALISTIC.inertia_spread, cutoff=values["cutoff"],
        hold=int(round(setup.hold_s / control_dt)), kernel=setup.kernel,
        scenario=cell_scenario(cell))
    return config, reference, settings


def cell_scenario(cell: Cell) -> str:
    """The scenario a cell's numbers come from, as its summary names it."""
    return "realistic" if not cell.changes else f"realistic, {cell.factor} {cell.level}"


def run_cell(cell: Cell, setup: StudySetup, out: Path, *, progress: bool = False) -> dict:
    """One cell's Monte Carlo in folder out; its row of the study's table (every number over all legs)."""
    config, reference, settings = cell_config(cell, setup)
    stats, timing = montecarlo.run_monte_carlo(config, setup.p_nom, reference, settings, out, progress=progress)
    well = montecarlo.read_well_determined(out)
    summary = montecarlo.summarise(stats, config, settings, timing, {}, well, setup.p_nom)
    links = lambda key, q: [summary[key][link][q] for link in LEG.body_names]
    ident = summary["identifiability"]
    return {"factor": cell.factor, "level": cell.level, "scenario": summary["scenario"], "legs": summary["legs"],
            "converged": summary["converged"], "converged_fraction": summary["converged_fraction"],
            "converged_ci95": summary["converged_ci95"],
            "converged_all_directions": summary["converged_all_directions"],
            "converged_fraction_all_directions": summary["converged_fraction_all_directions"],
            "converged_ci95_all_directions": summary["converged_ci95_all_directions"],
            "convergence_time_p50_s": summary["convergence_time_s"]["p50"],
            "convergence_time_p50_ci95": summary["convergence_time_s"]["p50_ci95"],
            "final_rel_error_p50": summary["final_rel_error"]["p50"],
            "final_rel_error_p95": summary["final_rel_error"]["p95"],
            "period_mean_error_p50": summary["final_rel_error_period_mean"]["p50"],
            "final_rel_error_all_directions_p50": summary["final_rel_error_all_directions"]["p50"],
            "first_moment_error_p50": links("first_moment_error_kg_m", "p50"),
            "first_moment_error_p95": links("first_moment_error_kg_m", "p95"),
            "com_error_mm_p50": links("com_distance_error_mm", "p50"),
            "com_error_mm_p95": links("com_distance_error_mm", "p95"),
            "com_floor_mm_p50": links("com_floor_mm", "p50"), "com_floor_mm_p95": links("com_floor_mm", "p95"),
            "well_determined": ident["well_determined"], "singular_values": ident["singular_values"],
            "weak_directions": ident["weak_directions"], "truth": summary["truth"],
            "tracking_rms_p50": summary["tracking_rms"]["p50"], "diverged": summary["diverged"],
            "compile_s": timing["compile_s"], "run_s": timing["run_s"]}


def run_cells(setup: StudySetup, out: Path, done: dict | None = None, *, progress: bool = False):
    """Every cell of ``SENSITIVITY`` in order, as (cell, row, how): how is "run", "earlier" (taken from ``done``,
    {(factor, level): row} of an earlier run) or "same" (a cell whose values equal an earlier cell's: its row,
    relabelled and naming that cell in ``same_run_as``). Cell i runs in folder out/cell_ii."""
    done, runs = done or {}, {}
    for i, cell in enumerate(SENSITIVITY):
        key = repr(sorted(cell_values(cell, setup).items()))
        row, how = done.get((cell.factor, cell.level)), "earlier"
        if row is None and key in runs:
            first = runs[key]
            row, how = {**first, "factor": cell.factor, "level": cell.level, "scenario": cell_scenario(cell),
                        "same_run_as": [first["factor"], first["level"]]}, "same"
        if row is None:
            row, how = run_cell(cell, setup, Path(out) / f"cell_{i:02d}", progress=progress), "run"
        runs.setdefault(key, row)
        yield cell, row, how


def format_row(row: dict) -> str:
    """A markdown table row (``TABLE_HEADER``'s columns), every number over all the cell's legs."""
    fmt = lambda x, f=".2g": "never" if x is None else format(x, f)
    pair = lambda xs, f=".2g": " / ".join(fmt(x, f) for x in xs)
    share = lambda key: (f"{montecarlo.format_fraction(row[key])} "
                         f"[{', '.join(map(montecarlo.format_fraction, row[key.replace('fraction', 'ci95')]))}]")
    return (f"| {row['factor']} | {row['level']} | {share('converged_fraction')} | "
            f"{share('converged_fraction_all_directions')} | {fmt(row['convergence_time_p50_s'], '.2f')} | "
            f"{fmt(row['final_rel_error_p50'])} / {fmt(row['period_mean_error_p50'])} | "
            f"{pair(row['first_moment_error_p50'])} | {pair(row['com_error_mm_p50'])} | "
            f"{pair(row['com_floor_mm_p50'])} | {row['diverged']} |")


TABLE_HEADER = ("| factor | level | converged [95 %] | all directions [95 %] | median t s | "
                "final error p50 (last step / last period) | first-moment error p50 kg m (upper / lower) | "
                "CoM error p50 mm at m_nom (upper / lower) | mass floor p50 mm (upper / lower) | diverged |\n"
                "|---|---|---|---|---|---|---|---|---|---|")


def tune_excitation(setup: StudySetup, *, legs: int = 8, duration: float = 1.0, iters: int = 20,
                    loss: str = "information", progress: bool = False) -> _trajectories.MultiSine:
    """The default multi-sine tuned by ``jaxleg.tuning.tune`` (Adam) for the baseline, on legs of its own.

    ``loss="information"`` (the default): the information-based design, which raises the
    information matrix's smallest eigenvalues with the rest (its mean log-eigenvalue; no
    simulation); ``"error"``: through the baseline's closed loop (the realistic scenario), on
    ``legs`` training legs of seed ``setup.seed + 100`` (disjoint from the study's) and
    episodes of ``duration`` s. Only the multi-sine's coefficients are kept: the
    cells vary the excitation alone.
    """
    from jaxleg import _tuning
    config, _, settings = cell_config(Cell("excitation", "multisine", {}), setup)
    realistic = REALISTIC
    train = _tuning.TuneConfig(loop=config.loop._replace(n_steps=int(round(duration / config.loop.control_dt))),
                               loss=loss)
    legs_, keys = _tuning.training_legs(setup.p_nom, legs, config.population.spread, setup.seed + 100,
                                        mass_spread=realistic.mass_spread, inertia_spread=realistic.inertia_spread)
    start = _trajectories.default_multisine(dtype=setup.p_nom.mass.dtype)
    result = _tuning.tune(train, setup.p_nom, start, settings, legs_, keys, iters=iters, progress=progress)
    return result.reference


HOLDS = 0.95  # the verdict "converges" holds in a cell where at least this fraction of its legs converged


def _cells(rows: list[dict]):
    cell = {(r["factor"], r["level"]): r for r in rows}
    level = lambda factor, x: next(r for r in rows if r["factor"] == factor and r["level"].startswith(f"{x:g}x"))
    return cell, level


def verdict_ranges(rows: list[dict]) -> list[str]:
    """Per factor (in the study's order), the levels where the paper's well-determined verdict holds (at least
    ``HOLDS`` of the legs converged) and where it flips: the headline's lines, computed from rows."""
    lines, factors = [], []
    for r in rows:
        if r["factor"] not in factors and r["factor"] not in ("strategy", "acceleration, no plant effects"):
            factors.append(r["factor"])
    for factor in factors:
        cells = [r for r in rows if r["factor"] == factor]
        holds = [r["level"] for r in cells if r["converged_fraction"] >= HOLDS]
        flips = [f"{r['level']} ({montecarlo.format_fraction(r['converged_fraction'])})" for r in cells
                 if r["converged_fraction"] < HOLDS]
        lines.append(f"{factor}: holds at {', '.join(holds) or 'no level'}"
                     + (f"; flips at {', '.join(flips)}" if flips else "; flips at none"))
    return lines


def reading(rows: list[dict]) -> dict[str, bool]:
    """The study's reading (README, docs/statistics.md, notebook 05) as checks: {statement: whether rows bear it out}.

    rows: one per cell of ``SENSITIVITY`` (``run_cell``'s dicts, or sensitivity.json's "rows"), whatever their
    size: notebook 05 asserts every statement on its CPU-sized rows, tests/test_docs.py on the committed table's.
    Each causal statement compares cells that differ in that one factor.
    """
    cell, level = _cells(rows)
    base = cell[("strategy", "com + rls-sqrt")]
    frac = lambda r: r["converged_fraction"]
    every = lambda r: r["converged_fraction_all_directions"]
    final = lambda r: r["final_rel_error_p50"]
    ratio = lambda r: r["singular_values"][-1] / r["singular_values"][0]
    strategy = lambda name: cell[("strategy", name)]
    noise = lambda factor: [r for r in rows if r["factor"] == factor]
    effects = lambda x: level("all three effects", x)
    physical = "inertial + rls-physical"
    return {
        "the paper's strategy converges on the well-determined directions on at least 95 % of the legs, "
        "on all identifiable directions on none":
            frac(base) >= HOLDS and every(base) == 0.0 and base["well_determined"] == 4,
        "its weakest direction, below 1 % of the largest singular value, is what differs: a cutoff under its "
        "ratio (which counts it) leaves no leg converged, every cutoff above it gives the baseline's fraction":
            ratio(base) < 0.01 and frac(cell[("cutoff", "0.001")]) == 0.0 and 0.001 < ratio(base) < 0.003
            and all(frac(cell[("cutoff", f"{c:g}")]) == frac(base) for c in (0.003, 0.01, 0.03, 0.1)),
        "the plant effects keep the weak direction from converging: with friction, damping and bias off, at least "
        "90 % of the legs converge on all directions, from half their realistic size on none does":
            every(effects(0)) >= 0.9 and all(every(effects(x)) == 0.0 for x in (0.5, 1, 2)),
        "Coulomb friction is the effect that matters: alone at 2x it takes the converged fraction below 95 %, "
        "without it the final error is less than half the baseline's":
            frac(level("Coulomb friction", 2)) < HOLDS and final(level("Coulomb friction", 0)) < 0.5 * final(base),
        "damping and torque bias from 0 to 2x keep the fraction at or above 95 % and the final error within 15 % "
        "of the baseline's":
            all(frac(level(f, x)) >= HOLDS and abs(final(level(f, x)) / final(base) - 1) < 0.15
                for f in ("viscous damping", "torque bias") for x in EFFECT_SCALES),
        "mass errors are not what blocks convergence: with exact masses both fractions are the baseline's":
            frac(cell[("mass spread", "0%")]) == frac(base) and every(cell[("mass spread", "0%")]) == every(base),
        "at +-10 % masses the lower link's CoM error is the mass floor's size (within 25 %), with exact masses "
        "less than half of it":
            abs(base["com_error_mm_p50"][1] / base["com_floor_mm_p50"][1] - 1) < 0.25
            and cell[("mass spread", "0%")]["com_error_mm_p50"][1] < 0.5 * base["com_error_mm_p50"][1],
        "the upper link's CoM distance moves with the weak direction: its error is more than 5x its mass floor, "
        "while its identifiable first moment is within 3 % of the nominal one":
            base["com_error_mm_p50"][0] > 5 * base["com_floor_mm_p50"][0]
            and base["first_moment_error_p50"][0] < 0.03 * _upper_first_moment(),
        "position noise up to 1e-3 rad leaves the converged fraction at the baseline's":
            all(frac(r) == frac(base) for r in noise("position noise")),
        "velocity noise decides it: up to 3e-3 rad/s the fraction is at least 95 %, at 1e-2 rad/s and above at most "
        "0.1 %":
            all(frac(r) >= HOLDS for r in noise("velocity noise")[:3])
            and all(frac(r) <= 0.001 for r in noise("velocity noise")[4:]),
        "the hold-start (true) acceleration ends further off than the velocity difference only with the plant "
        "effects: without them it ends closer and converges on all directions on every leg":
            final(cell[("acceleration", "true")]) > final(cell[("acceleration", "difference")])
            and final(cell[("acceleration, no plant effects", "true")])
            < final(cell[("acceleration, no plant effects", "difference")])
            and every(cell[("acceleration, no plant effects", "true")]) == 1.0,
        "the tolerance flips the verdict between 0.01 (under 5 %) and 0.02 (at least 95 %)":
            frac(cell[("tolerance", "0.01")]) < 0.05 and frac(cell[("tolerance", "0.02")]) >= HOLDS,
        "10 s end at most 0.7x the 5 s error, 20 s no lower than 0.9x the 10 s (a bias, not a variance)":
            final(cell[("duration", "10 s")]) < 0.7 * final(cell[("duration", "5 s")])
            and final(cell[("duration", "20 s")]) > 0.9 * final(cell[("duration", "10 s")]),
        "on the well-determined directions the last step and the last period's mean agree within 25 %":
            abs(final(base) / base["period_mean_error_p50"] - 1) < 0.25,
        "the information-designed excitation raises the weakest direction's share of the largest and converges "
        "faster, with a lower first-moment error on both links":
            ratio(cell[("excitation", "tuned")]) > ratio(base)
            and cell[("excitation", "tuned")]["convergence_time_p50_s"] < base["convergence_time_p50_s"]
            and all(a < b for a, b in zip(cell[("excitation", "tuned")]["first_moment_error_p50"],
                                          base["first_moment_error_p50"])),
        "the paper's quintic converges on fewer than 10 % of the legs":
            frac(cell[("excitation", "quintic")]) < 0.1,
        "the physically consistent estimator converges on all identifiable directions on at least 99.9 % of the legs":
            min(frac(strategy(physical)), every(strategy(physical))) >= 0.999,
        "friction columns lift the paper's all-directions fraction above 0 and halve its final error at least":
            every(strategy("com + rls-sqrt, friction columns")) > 0.0
            and final(strategy("com + rls-sqrt, friction columns")) < 0.5 * final(base),
        "no strategy's lower-link CoM error is below 0.75x its mass floor: at +-10 % masses the mass, not the "
        "estimator, limits that CoM distance":
            all(r["com_error_mm_p50"][1] >= 0.75 * r["com_floor_mm_p50"][1] for r in rows if r["factor"] == "strategy"),
        "no leg diverged below 0.1 rad/s of velocity noise":
            all(r["diverged"] == 0 for r in rows if (r["factor"], r["level"]) != ("velocity noise", "0.1 rad/s")),
    }


def _upper_first_moment() -> float:
    """kg m, the nominal leg's m1 c1z + m2 L1 (what a torque about the hip sees)."""
    p = LegParams.default()
    return float(p.mass[0] * p.com[0, 2] + p.mass[1] * p.upper_length)
