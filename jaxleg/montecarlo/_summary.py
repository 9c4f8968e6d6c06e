"""The summary of a run, every number over all its legs, with its intervals, and the lines the command prints.

Never-converged and diverged legs count as +inf in every percentile; a percentile that falls on one is null.
"""

from __future__ import annotations

import math

import jax
import numpy as np

from jaxleg import _identifiable
from jaxleg._dims import LEG
from jaxleg._loop_config import LoopSettings
from jaxleg._params import LegParams
from jaxleg.montecarlo._config import MonteCarloConfig, settings_json
from jaxleg.montecarlo._stats import LegStats

Z95 = 1.959963984540054  # the standard normal's 97.5 % point


def leg_table(stats: LegStats) -> dict:
    """One row per leg, what DIR/legs.npz holds and every number of the summary is computed from.

    ``index``; ``convergence_time`` and ``convergence_time_all_directions`` s (inf: never);
    ``initial_rel_error``, ``final_rel_error`` (all directions), ``initial_well_determined_error``,
    ``well_determined_error`` (final), ``period_mean_error`` (over the last excitation period);
    ``theta_hat``, ``theta_true`` (legs, n); ``first_moment``, ``true_first_moment`` and
    ``first_moment_error`` (legs, 2) kg m; ``com_distance``, ``true_com_distance`` (legs, 2) m,
    ``com_distance_error_mm`` and ``com_floor_mm`` (legs, 2); ``mass_true`` (legs, 2) kg;
    ``tracking_rms`` rad; ``diverged``; ``nonphysical_fraction``; ``final_error_per_param`` (legs, n).
    A diverged leg's frozen values mean nothing: its errors and tracking are +inf.
    """
    bad = np.asarray(stats.diverged, bool)
    f64 = lambda x: np.asarray(x, np.float64)
    worst = lambda x: np.where(bad.reshape(bad.shape + (1,) * (np.ndim(x) - 1)) | ~np.isfinite(x), np.inf, f64(x))
    com, true = f64(stats.com_distance), f64(stats.true_com_distance)
    first, true_first = f64(stats.first_moment), f64(stats.true_first_moment)
    return {"index": np.arange(bad.shape[0]), "true_com_distance": true, "com_distance": com,
            "convergence_time": f64(stats.convergence_time),
            "convergence_time_all_directions": f64(stats.convergence_time_all_directions),
            "initial_rel_error": f64(stats.initial_rel_error),
            "initial_well_determined_error": f64(stats.initial_well_determined_error),
            "final_rel_error": worst(stats.final_rel_error),
            "well_determined_error": worst(stats.final_well_determined_error),
            "period_mean_error": worst(stats.period_mean_error),
            "theta_hat": worst(stats.theta_hat), "theta_true": f64(stats.theta_true),
            "first_moment": first, "true_first_moment": true_first,
            "first_moment_error": worst(np.abs(first - true_first)),
            "com_distance_error_mm": worst(1e3 * np.abs(com - true)), "com_floor_mm": 1e3 * f64(stats.com_floor),
            "mass_true": f64(stats.mass_true), "tracking_rms": worst(stats.tracking_rms), "diverged": bad,
            "nonphysical_fraction": f64(stats.nonphysical_fraction),
            "final_error_per_param": worst(stats.final_error_per_param)}


def _percentile(x: np.ndarray, q: float) -> np.ndarray:
    """numpy's linear percentile along axis 0, where an infinite sample enters only the interpolations it is in.

    (np.percentile takes x_lo + 0 * (inf - x_lo) = nan when q falls exactly on a finite sample next to an inf.)
    """
    x = np.sort(np.asarray(x, np.float64), axis=0)
    position = (x.shape[0] - 1) * q / 100.0
    lo, frac = int(np.floor(position)), position - np.floor(position)
    if frac == 0.0:
        return x[lo]
    with np.errstate(invalid="ignore"):
        return x[lo] + frac * (x[lo + 1] - x[lo])


def _percentiles(x, qs) -> dict:
    """{pQ: value} over all of x along axis 0 (inf counting as inf); a percentile that is not finite is None."""
    clean = lambda v: float(v) if np.isfinite(v) else None
    values = [_percentile(x, q) for q in qs]
    return {f"p{q}": (clean(v) if np.ndim(v) == 0 else [clean(u) for u in v]) for q, v in zip(qs, values)}


def wilson_interval(successes: int, n: int, z: float = Z95) -> list[float]:
    """The Wilson score interval [lo, hi] of a binomial proportion successes / n (95 % by default)."""
    p = successes / n
    centre = (p + z**2 / (2 * n)) / (1 + z**2 / n)
    half = z * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / (1 + z**2 / n)
    # at p = 0 (p = 1) the lower (upper) end is exactly 0 (1); rounding would leave 1 - 1e-16 (256 of 256)
    return [0.0 if successes == 0 else max(0.0, centre - half), 1.0 if successes == n else min(1.0, centre + half)]


def quantile_interval(x, q: float = 0.5, level: float = 0.95) -> list[float | None]:
    """A distribution-free confidence interval of the q-quantile of x, from its order statistics.

    The number of samples below the true quantile is Binomial(n, q); the interval is
    [x_(l), x_(u)] with l and u that binomial's (1 - level)/2 and (1 + level)/2 points
    (1-based order statistics; coverage at least ``level`` up to the binomial's
    discreteness). An end that is not finite (a never-converged leg) is None.
    """
    x = np.sort(np.asarray(x, np.float64))
    n = x.size
    k = np.arange(n + 1)
    log_pmf = (math.lgamma(n + 1) - np.vectorize(math.lgamma)(k + 1.0) - np.vectorize(math.lgamma)(n - k + 1.0)
               + k * math.log(q) + (n - k) * math.log1p(-q))
    cdf = np.cumsum(np.exp(log_pmf - log_pmf.max()))
    cdf /= cdf[-1]
    alpha = (1 - level) / 2
    lo = int(np.searchsorted(cdf, alpha, side="left"))  # P(B <= lo) >= alpha
    hi = int(np.searchsorted(cdf, 1 - alpha, side="left")) + 1
    clean = lambda v: float(v) if np.isfinite(v) else None
    return [clean(x[max(lo, 1) - 1]), clean(x[min(hi, n) - 1])]


def summarise(stats: LegStats, config: MonteCarloConfig, settings: LoopSettings, timing: dict,
              versions: dict, well: _identifiable.WellDetermined | None = None, p_nom: LegParams | None = None
              ) -> dict:
    """The summary.json dictionary, every number over all legs (see ``summary_of_table``).

    ``timing`` is ``run_monte_carlo``'s; its kernel and block (those that ran) replace config's.
    ``well`` (``read_well_determined(DIR)``) and ``p_nom`` add the spectrum and the weak directions in words.
    """
    summary = summary_of_table(leg_table(stats), config)
    ran = {field: timing[field] for field in ("kernel", "block") if field in timing}
    return {
        "config": config.replace(**ran).to_json(),
        "settings": settings_json(settings),
        **summary,
        **({"identifiability": identifiability_summary(well, config.loop.params, p_nom)} if well is not None else {}),
        "plant_steps_per_s": timing["plant_steps"] / timing["run_s"] if timing["run_s"] > 0 else None,
        "compile_s": timing["compile_s"],
        "run_s": timing["run_s"],
        "devices": [f"{d.platform}:{d.device_kind}" for d in jax.devices()],
        "dtype": np.dtype(stats.final_rel_error.dtype).name,
        "seed": config.population.seed,
        "versions": versions,
    }


def identifiability_summary(well: _identifiable.WellDetermined, params: str, p_nom: LegParams | None) -> dict:
    """The spectrum of a run's regressor and, with p_nom, each weak direction in physical terms."""
    s = np.asarray(well.singular_values, np.float64)
    weak = [i for i in range(s.shape[0]) if i not in set(well.well_determined.tolist())]
    return {"singular_values": s.tolist(), "ratio_to_largest": (s / s[0]).tolist(), "cutoff": well.cutoff,
            "well_determined": len(well.well_determined), "period_s": well.period_s,
            "weak_directions": [] if p_nom is None else [
                f"{s[i] / s[0]:.2g} of the largest: " + _identifiable.describe(params, p_nom, well.directions[i])
                for i in weak if s[i] > s[0] * 1e-6]}


def _links(x: np.ndarray) -> dict:
    """{upper, lower}: p50 with its 95 % interval, p95 and max of a (legs, 2) per-link column, over all legs; {} for
    a robot's (legs, 0)."""
    return {link: {**_percentiles(x[:, i], (50, 95)), "max": _percentiles(x[:, i], (100,))["p100"],
                   "p50_ci95": quantile_interval(x[:, i])} for i, link in enumerate(LEG.body_names[:x.shape[1]])}


def _errors(x: np.ndarray) -> dict:
    return {**_percentiles(x, (5, 50, 95)), "max": _percentiles(x, (100,))["p100"], "p50_ci95": quantile_interval(x)}


def summary_of_table(table: dict, config: MonteCarloConfig) -> dict:
    """The statistics of a per-leg table (``leg_table``, DIR/legs.npz), over all its legs.

    Fractions have the number of legs as denominator. Never-converged and diverged legs
    count as +inf convergence time, diverged legs as +inf error and tracking, so they
    enter every percentile; a percentile that falls on them is None. ``converged`` is
    judged on the well-determined directions, ``converged_all_directions`` on all
    identifiable ones.
    """
    n = int(table["index"].shape[0])
    counts = {key: int(np.sum(np.isfinite(table[column]))) for key, column in
              (("converged", "convergence_time"), ("converged_all_directions", "convergence_time_all_directions"))}
    conv = table["convergence_time"]
    return {
        "scenario": config.scenario,
        "truth": config.truth,
        "legs": n,
        "tol": config.convergence.tol,
        "hold_s": config.convergence.hold * config.loop.control_dt,
        "cutoff": config.convergence.cutoff,
        "converged": counts["converged"],
        "converged_fraction": counts["converged"] / n,
        "converged_ci95": wilson_interval(counts["converged"], n),
        "converged_all_directions": counts["converged_all_directions"],
        "converged_fraction_all_directions": counts["converged_all_directions"] / n,
        "converged_ci95_all_directions": wilson_interval(counts["converged_all_directions"], n),
        "convergence_time_s": {**_percentiles(conv, (5, 50, 95)), "p50_ci95": quantile_interval(conv)},
        "convergence_time_s_all_directions": {**_percentiles(table["convergence_time_all_directions"], (5, 50, 95)),
                                              "p50_ci95": quantile_interval(table["convergence_time_all_directions"])},
        "converged_at_start": float(np.mean(table["initial_well_determined_error"] < config.convergence.tol)),
        "initial_rel_error": _percentiles(table["initial_well_determined_error"], (5, 50, 95)),
        "final_rel_error": _errors(table["well_determined_error"]),
        "final_rel_error_period_mean": _errors(table["period_mean_error"]),
        "final_rel_error_all_directions": _errors(table["final_rel_error"]),
        "final_rel_error_per_param": _percentiles(table["final_error_per_param"], (50, 95)),
        "first_moment_error_kg_m": _links(table["first_moment_error"]),
        "com_distance_error_mm": _links(table["com_distance_error_mm"]),
        "com_floor_mm": _links(table["com_floor_mm"]),
        "com_distance_readout": (None if not table["com_distance_error_mm"].shape[1] else
                                 "estimated first moment over the nominal mass" if config.loop.params != "base" else
                                 "identified first moment over the nominal mass, the upper link's less L1 m2,nom"),
        "tracking_rms": _percentiles(table["tracking_rms"], (50, 95)),
        # base parameters fix no single leg's inertials: whether one physical leg has them is not judged
        "nonphysical": None if config.loop.params == "base" else {
            "legs_fraction": float(np.mean(table["nonphysical_fraction"] > 0)),
            "steps_fraction": float(np.mean(table["nonphysical_fraction"]))},
        "diverged": int(np.sum(table["diverged"])),
        "diverged_fraction": float(np.mean(table["diverged"])),
    }


def format_fraction(x: float) -> str:
    """A fraction in fixed point with at least two significant digits of x, or of 1 - x above one half: 0.00023,
    0.33, 0.99977; 0 and 1 exactly as "0" and "1" (so 1 converged leg of 16 384 never prints as 0)."""
    if x <= 0.0 or x >= 1.0:
        return "0" if x <= 0.0 else "1"
    distance = min(x, 1.0 - x)
    return f"{x:.{max(2, 1 - math.floor(math.log10(distance)))}f}"


def format_summary(summary: dict) -> str:
    """The statistics of a summary as the lines the command prints (never: a leg that did not converge)."""
    fmt = lambda x: "never" if x is None else f"{x:.3g}"
    ci = lambda pair: f"[{fmt(pair[0])}, {fmt(pair[1])}]"
    share = lambda key, suffix="": (
        f"{format_fraction(summary[key + '_fraction' + suffix])} ({summary[key + suffix]} of {summary['legs']} legs), "
        f"95 % interval [{', '.join(map(format_fraction, summary[key + '_ci95' + suffix]))}]")
    ct, fe, ie = summary["convergence_time_s"], summary["final_rel_error"], summary["initial_rel_error"]
    pm, fa = summary["final_rel_error_period_mean"], summary["final_rel_error_all_directions"]
    links = lambda name, key: [
        f"  {name + ', ' + link:34s} p50 {fmt(summary[key][link]['p50'])} {ci(summary[key][link]['p50_ci95'])}  "
        f"p95 {fmt(summary[key][link]['p95'])}  max {fmt(summary[key][link]['max'])}" for link in summary[key]]
    lines = [
        f"  {'converged fraction':34s} {share('converged')} (tol {summary['tol']:g} on the well-determined "
        f"directions, held for the last {summary['hold_s']:g} s)",
        f"  {'  on all identifiable directions':34s} {share('converged', '_all_directions')}",
        f"  {'convergence time s':34s} p5 {fmt(ct['p5'])}  p50 {fmt(ct['p50'])} {ci(ct['p50_ci95'])}  "
        f"p95 {fmt(ct['p95'])}",
        f"  {'initial relative error':34s} p5 {fmt(ie['p5'])}  p50 {fmt(ie['p50'])}  p95 {fmt(ie['p95'])}; "
        f"within tol at t = 0: {summary['converged_at_start']:.3f}",
        f"  {'final relative error':34s} p5 {fmt(fe['p5'])}  p50 {fmt(fe['p50'])} {ci(fe['p50_ci95'])}  "
        f"p95 {fmt(fe['p95'])}  max {fmt(fe['max'])}  (truth: {summary['truth']})",
        f"  {'  its mean over the last period':34s} p50 {fmt(pm['p50'])} {ci(pm['p50_ci95'])}  p95 {fmt(pm['p95'])}",
        f"  {'  on all identifiable directions':34s} p50 {fmt(fa['p50'])} {ci(fa['p50_ci95'])}  p95 {fmt(fa['p95'])}",
        *links("first-moment error kg m", "first_moment_error_kg_m"),
        *links("CoM distance error mm", "com_distance_error_mm"),
        *links("  mass floor (m c / m_nom) mm", "com_floor_mm"),
        f"  {'tracking RMS rad':34s} p50 {fmt(summary['tracking_rms']['p50'])}  "
        f"p95 {fmt(summary['tracking_rms']['p95'])}",
        f"  {'non-physical estimates':34s} " + (
            "not judged (base parameters fix no single leg's inertials)" if summary["nonphysical"] is None else
            f"in {summary['nonphysical']['legs_fraction']:.3f} of the legs, "
            f"{summary['nonphysical']['steps_fraction']:.3f} of the steps"),
        f"  {'diverged legs':34s} {summary['diverged']} ({summary['diverged_fraction']:.3f})",
    ]
    if "identifiability" in summary:
        ident = summary["identifiability"]
        lines.insert(2, f"  {'well-determined directions':34s} {ident['well_determined']} of "
                        f"{len(ident['singular_values'])} (singular value >= {ident['cutoff']:g} x the largest, "
                        f"over {ident['period_s']:g} s of the reference)")
        lines[3:3] = [f"  {'  weak':34s} {w}" for w in ident["weak_directions"]]
    return "\n".join(lines)
