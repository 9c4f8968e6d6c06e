"""Monte Carlo driver: statistics on known cases, honest definitions, resume, refusal, sharding, divergence."""

import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxleg
from jaxleg import montecarlo

P_NOM = jaxleg.LegParams.default()
REF = jaxleg.default_multisine()
LOOP = jaxleg.LoopConfig(n_steps=40)


def _config(**overrides):
    values = dict(legs=6, spread=0.2, tol=0.05, chunk=2, seed=3, hold=10)
    values.update(overrides)
    return montecarlo.MonteCarloConfig.make(values.pop("loop", LOOP), **values)


def _synthetic_log(rel_error, diverged=False):
    k = len(rel_error)
    t = jnp.arange(k) * 0.01
    q = jnp.zeros((k, 4))
    theta = jnp.ones((k, 5))
    return jaxleg.Log(t=t, q=q + 0.1, qd=q, qdd=q, q_ref=q, tau=q, theta_hat=theta.at[:, 1].set(1.1),
                      theta_true=theta, trace_p=t, pred_error=t, rel_error=jnp.asarray(rel_error),
                      physical=jnp.arange(k) >= 10, diverged=jnp.full(k, diverged))


WELL = jaxleg.identification.well_determined(LOOP, P_NOM, REF, jaxleg.LoopSettings.default())


def _stats(log, hold, well=WELL):
    """leg_stats of a synthetic log; the convergence rule read off its all-directions time (log.rel_error's)."""
    stats = montecarlo.leg_stats(log, P_NOM, P_NOM, _config(tol=0.05, hold=hold, loop=LOOP._replace(n_steps=200)),
                                   well)
    return stats._replace(convergence_time=stats.convergence_time_all_directions)


def test_leg_stats_on_a_synthetic_log_with_known_answers():
    # above tol, dips below, rises again at step 3, then below from step 4 on: converged at 0.04 s
    stats = _stats(_synthetic_log([0.5, 0.01, 0.02, 0.2, 0.04, 0.03, 0.01] + [0.001] * 193), hold=100)
    np.testing.assert_allclose(stats.convergence_time, 0.04)
    np.testing.assert_allclose(stats.initial_rel_error, 0.5)
    # first moments: theta_b = 1.1 moves m1 c1z by 10 %; the lumped m1 c1z + m2 L1 and m2 c2z otherwise nominal
    m, lc, length = np.asarray(P_NOM.mass), np.asarray(P_NOM.com[:, 2]), float(P_NOM.upper_length)
    np.testing.assert_allclose(stats.first_moment, [1.1 * m[0] * lc[0] + m[1] * length, m[1] * lc[1]], rtol=1e-12)
    np.testing.assert_allclose(stats.true_first_moment, [m[0] * lc[0] + m[1] * length, m[1] * lc[1]], rtol=1e-12)
    np.testing.assert_allclose(stats.com_floor, [0.0, 0.0], atol=1e-15)  # the plant has the nominal masses
    np.testing.assert_allclose(stats.tracking_rms, 0.1)
    np.testing.assert_allclose(stats.final_error_per_param, [0, 0.1, 0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(stats.nonphysical_fraction, 10 / 200)
    # theta_b = 1.1: the upper CoM distance 10 % beyond the nominal leg's, the lower one exact
    np.testing.assert_allclose(stats.com_distance, [0.22, 0.18])
    np.testing.assert_allclose(stats.true_com_distance, [0.20, 0.18])
    never = _stats(_synthetic_log([0.5] * 10 + [0.01] * 189 + [0.06]), hold=0)
    assert np.isinf(never.convergence_time)
    always = _stats(_synthetic_log([0.01] * 200), hold=100)
    assert float(always.convergence_time) == 0.0
    broken = _stats(_synthetic_log([0.01] * 200, diverged=True), hold=0)
    assert np.isinf(broken.convergence_time) and bool(broken.diverged)


def test_a_leg_that_dips_below_tol_at_the_end_has_not_converged():
    # below tol only for the last 0.5 s: converged without a hold, never with the default 1 s
    log = _synthetic_log([0.5] * 150 + [0.01] * 50)
    np.testing.assert_allclose(_stats(log, hold=0).convergence_time, 1.5)
    np.testing.assert_allclose(_stats(log, hold=50).convergence_time, 1.5)
    assert np.isinf(_stats(log, hold=51).convergence_time)
    assert np.isinf(_stats(log, hold=int(round(montecarlo.DEFAULT_HOLD_S / 0.01))).convergence_time)


def _table(convergence, final, diverged=None, initial=None):
    n = len(convergence)
    diverged = np.zeros(n, bool) if diverged is None else np.asarray(diverged)
    initial = np.full(n, 0.2) if initial is None else np.asarray(initial)
    stats = montecarlo.LegStats(
        rel_error=np.ones((n, 3)), well_determined_error=np.ones((n, 3)), final_error_per_param=np.ones((n, 5)),
        initial_rel_error=initial, initial_well_determined_error=initial, final_rel_error=10 * np.asarray(final),
        final_well_determined_error=np.asarray(final, float), period_mean_error=2 * np.asarray(final, float),
        convergence_time=np.asarray(convergence, float), convergence_time_all_directions=np.full(n, np.inf),
        tracking_rms=np.full(n, 1e-3), nonphysical_fraction=np.array([0.0, 0.5] + [0.0] * (n - 2)),
        theta_hat=np.ones((n, 5)), theta_true=np.ones((n, 5)), first_moment=np.tile([1.2, 0.27], (n, 1)),
        true_first_moment=np.tile([1.21, 0.27], (n, 1)), com_distance=np.tile([0.201, 0.18], (n, 1)),
        true_com_distance=np.tile([0.2, 0.18], (n, 1)), mass_true=np.tile([3.0, 1.5], (n, 1)),
        com_floor=np.tile([0.002, 0.0], (n, 1)), diverged=diverged)
    return stats


def test_summary_counts_every_leg_in_every_statistic():
    stats = _table([0.1, 0.2, 0.3, np.inf, np.inf], [1e-6, 2e-6, 3e-6, 4e-6, 0.3],
                   diverged=[False, False, False, False, True], initial=[0.2, 0.2, 0.2, 0.2, 0.01])
    summary = montecarlo.summarise(stats, _config(legs=5), jaxleg.LoopSettings.default(),
                                     {"compile_s": 1.0, "run_s": 2.0, "plant_steps": 10}, {"jax": jax.__version__})
    assert summary["legs"] == 5 and summary["diverged"] == 1 and summary["diverged_fraction"] == 0.2
    assert summary["converged_fraction"] == 3 / 5  # the never-converged and the diverged leg count
    # the Wilson score interval of 3 of 5 (closed form, Wilson 1927)
    np.testing.assert_allclose(summary["converged_ci95"], [0.2307, 0.8824], atol=5e-5)
    ct = summary["convergence_time_s"]
    np.testing.assert_allclose(ct["p50"], 0.3)
    assert ct["p95"] is None  # falls between two legs that never converged
    assert summary["final_rel_error"]["max"] is None  # the diverged leg's error counts as infinite
    np.testing.assert_allclose(summary["final_rel_error"]["p50"], 3e-6)
    assert summary["converged_at_start"] == 0.2
    np.testing.assert_allclose(summary["com_distance_error_mm"]["upper"]["p50"], 1.0)
    assert summary["com_distance_error_mm"]["upper"]["max"] is None
    assert summary["nonphysical"] == {"legs_fraction": 0.2, "steps_fraction": 0.1}
    assert summary["truth"] == "exact" and summary["scenario"] == "custom" and summary["hold_s"] == 0.1
    # beside them: all directions (none converged here), the period mean, first moments and the mass floor
    assert summary["converged_all_directions"] == 0 and summary["converged_fraction_all_directions"] == 0.0
    np.testing.assert_allclose(summary["final_rel_error_all_directions"]["p50"], 3e-5)
    np.testing.assert_allclose(summary["final_rel_error_period_mean"]["p50"], 6e-6)
    np.testing.assert_allclose(summary["first_moment_error_kg_m"]["upper"]["p50"], 0.01)
    assert summary["first_moment_error_kg_m"]["upper"]["max"] is None  # the diverged leg's
    np.testing.assert_allclose(summary["com_floor_mm"]["upper"]["p50"], 2.0)
    assert summary["converged"] == 3
    assert _config(mass_spread=0.1).truth == "best 5-parameter fit"
    assert _config(mass_spread=0.1, loop=LOOP._replace(params="inertial")).truth == "exact"
    for key in ("config", "settings", "plant_steps_per_s", "compile_s", "run_s", "devices", "dtype", "seed",
                "versions", "final_rel_error_per_param", "tracking_rms", "initial_rel_error"):
        assert key in summary


def test_intervals_against_closed_forms_and_their_coverage():
    # Wilson: 0 of 10 -> [0, z^2 / (n + z^2)]; all of them -> [n / (n + z^2), 1]
    z2 = 1.959963984540054 ** 2
    np.testing.assert_allclose(montecarlo.wilson_interval(0, 10), [0.0, z2 / (10 + z2)], atol=1e-12)
    np.testing.assert_allclose(montecarlo.wilson_interval(10, 10), [10 / (10 + z2), 1.0], atol=1e-12)
    # the median of 10 samples: the 2nd and 9th order statistics (coverage 97.9 %); of 9, the 2nd and 8th
    assert montecarlo.quantile_interval(np.arange(1.0, 11.0)) == [2.0, 9.0]
    assert montecarlo.quantile_interval([1.0, 2.0, 3.0, 4.0, np.inf, np.inf, np.inf, np.inf, np.inf]) == [2.0, None]
    # coverage of the median's interval over many samples from a known distribution
    rng = np.random.default_rng(0)
    hits = [lo <= 0.0 <= hi for lo, hi in (montecarlo.quantile_interval(rng.normal(size=41)) for _ in range(400))]
    assert 0.92 <= np.mean(hits) <= 1.0


def test_legs_npz_holds_what_the_summary_is_computed_from(tmp_path):
    config = _config(mass_spread=0.1, inertia_spread=0.1)
    settings = jaxleg.LoopSettings.default(p0=1e4, q_noise=1e-4, qd_noise=1e-3)
    stats, timing = montecarlo.run_monte_carlo(config, P_NOM, REF, settings, tmp_path, progress=False)
    summary = montecarlo.summarise(stats, config, settings, timing, {})
    assert config.execution.kernel == "auto" and summary["config"]["execution"]["kernel"] == "xla"  # what ran, on this CPU
    assert config.execution.block == 0 and summary["config"]["execution"]["block"] == json.loads(
        (tmp_path / "config.json").read_text())["execution"]["block"] > 0
    legs = dict(np.load(tmp_path / "legs.npz"))
    assert set(legs) >= {"index", "true_com_distance", "convergence_time", "initial_rel_error", "final_rel_error",
                         "com_distance_error_mm", "tracking_rms", "diverged", "nonphysical_fraction", "theta_hat",
                         "theta_true", "mass_true", "well_determined_error", "first_moment_error", "com_floor_mm"}
    assert legs["theta_hat"].shape == legs["theta_true"].shape == (6, 5) and legs["mass_true"].shape == (6, 2)
    # the well-determined error and the first moments, recomputed from the stored estimate, truth and directions
    well = np.load(tmp_path / "identifiability.npz")
    rows = well["directions"][well["well_determined"]]
    d = legs["theta_hat"] - legs["theta_true"]
    np.testing.assert_allclose(legs["well_determined_error"], np.linalg.norm(d @ rows.T, axis=1)
                               / np.linalg.norm(legs["theta_true"] @ rows.T, axis=1), rtol=1e-9)
    basis = np.asarray(jaxleg.com_basis(P_NOM))
    pi_hat = legs["theta_hat"] @ basis.T
    length = float(P_NOM.upper_length)
    true_pi = np.asarray(jax.vmap(jaxleg.inertial_parameters)(jaxleg.perturb(
        jax.random.key(3), P_NOM, 6, com_spread=0.2, mass_spread=0.1, inertia_spread=0.1)))
    for estimate, truth, link in ((pi_hat[:, 3] + length * pi_hat[:, 10], true_pi[:, 3] + length * true_pi[:, 10], 0),
                                  (pi_hat[:, 13], true_pi[:, 13], 1)):
        np.testing.assert_allclose(legs["first_moment_error"][:, link], np.abs(estimate - truth), rtol=1e-9)
    np.testing.assert_allclose(legs["mass_true"], true_pi[:, [0, 10]], rtol=1e-12)
    np.testing.assert_allclose(legs["com_floor_mm"], 1e3 * np.abs(legs["true_com_distance"] * (
        legs["mass_true"] / np.asarray(P_NOM.mass) - 1)), rtol=1e-9)
    assert summary["converged_fraction_all_directions"] == np.mean(np.isfinite(legs["convergence_time_all_directions"]))
    np.testing.assert_array_equal(legs["index"], np.arange(6))
    assert legs["com_distance_error_mm"].shape == (6, 2)
    # recomputed with plain numpy from the table alone
    conv = legs["convergence_time"]
    assert summary["converged_fraction"] == np.mean(np.isfinite(conv))

    def percentile(x, q):  # linear interpolation between order statistics; an interpolation touching inf is None
        x = np.sort(x)
        pos = (x.size - 1) * q / 100
        lo, hi = int(np.floor(pos)), int(np.ceil(pos))
        value = x[lo] if lo == hi else x[lo] + (pos - lo) * (x[hi] - x[lo])
        return float(value) if np.isfinite(value) else None
    for q in (5, 50, 95):
        assert summary["convergence_time_s"][f"p{q}"] == percentile(conv, q)
        np.testing.assert_allclose(summary["final_rel_error"][f"p{q}"], np.percentile(legs["well_determined_error"], q))
        np.testing.assert_allclose(summary["final_rel_error_all_directions"][f"p{q}"],
                                   np.percentile(legs["final_rel_error"], q))
        np.testing.assert_allclose(summary["initial_rel_error"][f"p{q}"],
                                   np.percentile(legs["initial_well_determined_error"], q))
    for i, link in enumerate(("upper", "lower")):
        error = legs["com_distance_error_mm"][:, i]
        np.testing.assert_allclose(summary["com_distance_error_mm"][link]["p50"], np.median(error))
        np.testing.assert_allclose(summary["com_distance_error_mm"][link]["max"], np.max(error))
    np.testing.assert_allclose(legs["com_distance_error_mm"],
                               1e3 * np.abs(legs["com_distance"] - legs["true_com_distance"]))
    # the true CoM distances are the perturbed legs' own
    true = jaxleg.perturb(jax.random.key(3), P_NOM, 6, com_spread=0.2, mass_spread=0.1, inertia_spread=0.1)
    np.testing.assert_allclose(legs["true_com_distance"], np.asarray(true.com[:, :, 2]))
    np.testing.assert_allclose(summary["tracking_rms"]["p50"], np.median(legs["tracking_rms"]))
    assert summary["converged_at_start"] == np.mean(legs["initial_well_determined_error"] < config.convergence.tol)
    assert summary["truth"] == "best 5-parameter fit"


class _Interrupt(Exception):
    pass


@pytest.mark.parametrize("time_chunk", [0, 20])
def test_resume_after_interruption_equals_an_uninterrupted_run(tmp_path, time_chunk):
    config = _config(time_chunk=time_chunk)
    settings = jaxleg.LoopSettings.default(p0=1e4, q_noise=1e-4)
    stop_at = (1, 0)  # legs chunk 1 after its first time chunk (with time_chunk 0: the whole chunk)

    def interrupt(i, j):
        if (i, j) == stop_at:
            raise _Interrupt
    with pytest.raises(_Interrupt):
        montecarlo.run_monte_carlo(config, P_NOM, REF, settings, tmp_path / "a", progress=False,
                                     after_write=interrupt)
    written = sorted(p.name for p in (tmp_path / "a").glob("*.npz"))
    expected = ["chunk_00000.npz", "piece_00001_000.npz"] if time_chunk else ["chunk_00000.npz", "chunk_00001.npz"]
    assert written == expected  # only the piece in flight was lost
    assert not list((tmp_path / "a").glob(".*tmp"))  # no half-written files
    resumed, timing = montecarlo.run_monte_carlo(config, P_NOM, REF, settings, tmp_path / "a", progress=False)
    remaining = 2 * 40 + 2 * 20 if time_chunk else 2 * 40  # legs x control steps still to run
    done = 6 * 40 - remaining
    assert timing["plant_steps"] == (done + remaining) * 10  # the folder's total: both runs
    whole, _ = montecarlo.run_monte_carlo(config, P_NOM, REF, settings, tmp_path / "b", progress=False)
    for field in montecarlo.LegStats._fields:
        np.testing.assert_array_equal(getattr(resumed, field), getattr(whole, field), err_msg=field)
    assert np.all(whole.final_rel_error < whole.rel_error[:, 0])  # the statistics say something
    assert sorted(p.name for p in (tmp_path / "a").glob("*.npz")) == [f"chunk_0000{i}.npz" for i in range(3)] + [
        "identifiability.npz", "legs.npz"]


def test_a_folder_refuses_any_other_configuration_naming_what_differs(tmp_path):
    config = _config()
    settings = jaxleg.LoopSettings.default(p0=1e4)
    montecarlo.run_monte_carlo(config, P_NOM, REF, settings, tmp_path, progress=False)
    other_leg = P_NOM.replace(mass=P_NOM.mass * 1.1)
    other_ref = jaxleg.multisine(REF.center, REF.sin_coef * 0.9, REF.cos_coef, 0.5)
    cases = [((config.replace(spread=0.3), P_NOM, REF, settings), "population.spread"),
             ((config, P_NOM, REF, settings.replace(p0=jnp.asarray(1e5))), "settings.estimator.p0"),
             ((config, other_leg, REF, settings), "p_nom.mass"),
             ((config, P_NOM, other_ref, settings), "reference.sin_coef"),
             ((config, P_NOM, jaxleg.default_quintic(0.4), settings), "reference.type"),
             ((config.replace(hold=20), P_NOM, REF, settings), "convergence.hold"),
             ((config.replace(scenario="sensor"), P_NOM, REF, settings), "scenario"),
             ((config.replace(loop=LOOP._replace(n_steps=41)), P_NOM, REF, settings), "loop.n_steps"),
             ((config, *jax.tree.map(lambda x: x.astype(jnp.float32), (P_NOM, REF, settings))), "dtype")]
    for args, differs in cases:
        with pytest.raises(jaxleg.montecarlo.FolderError, match="another configuration") as error:
            montecarlo.run_monte_carlo(*args, tmp_path, progress=False)
        assert differs in str(error.value), (differs, str(error.value))
    pinned = json.loads((tmp_path / "config.json").read_text())
    assert pinned["versions"]["jaxleg"] == jaxleg.__version__ and pinned["p_nom"]["mass"] == [3.0, 1.5]


def test_time_chunks_give_the_statistics_of_the_whole_run(tmp_path):
    settings = jaxleg.LoopSettings.default(p0=1e4, q_noise=1e-4)
    pieces, _ = montecarlo.run_monte_carlo(_config(time_chunk=10), P_NOM, REF, settings, tmp_path / "a",
                                             progress=False)
    whole, _ = montecarlo.run_monte_carlo(_config(), P_NOM, REF, settings, tmp_path / "b", progress=False)
    for field in montecarlo.LegStats._fields:
        np.testing.assert_allclose(getattr(pieces, field), getattr(whole, field), rtol=1e-8, err_msg=field)
    # and both agree with leg_stats of the leg's own full rollout
    legs = jaxleg.perturb(jax.random.key(3), P_NOM, 6, com_spread=0.2)
    leg = jax.tree.map(lambda x: x[4], legs)
    key = jax.random.fold_in(jax.random.fold_in(jax.random.key(3), 1), 4)
    log = jaxleg.rollout(LOOP, leg, P_NOM, REF, settings, key)
    alone = montecarlo.leg_stats(log, leg, P_NOM, _config(), montecarlo.read_well_determined(tmp_path / "b"))
    for field in montecarlo.LegStats._fields:
        np.testing.assert_allclose(getattr(whole, field)[4], getattr(alone, field), rtol=1e-8, err_msg=field)


def test_mjx_plant_monte_carlo_equals_the_jax_plants(tmp_path):
    settings = jaxleg.LoopSettings.default(p0=1e4)
    config = _config(loop=jaxleg.LoopConfig(n_steps=20), legs=2, chunk=2)
    on_jax, _ = montecarlo.run_monte_carlo(config, P_NOM, REF, settings, tmp_path / "jax", progress=False)
    mjx_config = config._replace(loop=config.loop._replace(plant="mjx"))
    on_mjx, _ = montecarlo.run_monte_carlo(mjx_config, P_NOM, REF, settings, tmp_path / "mjx", progress=False)
    for field in ("rel_error", "final_rel_error", "tracking_rms"):
        np.testing.assert_allclose(getattr(on_mjx, field), getattr(on_jax, field), rtol=1e-6, err_msg=field)


def test_bad_monte_carlo_config_is_refused_naming_the_field(tmp_path):
    for field, value in (("time_chunk", 15), ("block", 3), ("legs", 0), ("distribution", "cauchy"), ("hold", 41),
                         ("tol", 0.0)):
        with pytest.raises(ValueError, match=f"MonteCarloConfig.{field}"):
            montecarlo.run_monte_carlo(_config(**{field: value}), P_NOM, REF, jaxleg.LoopSettings.default(),
                                         tmp_path, progress=False)
    with pytest.raises(ValueError, match="MonteCarloConfig.legs = 1000000000000: the run needs at least"):
        montecarlo.run_monte_carlo(_config(legs=10**12, chunk=128), P_NOM, REF, jaxleg.LoopSettings.default(),
                                     tmp_path, progress=False)
    assert not list(tmp_path.iterdir())  # refused before the folder was touched


def test_divergent_legs_do_not_spoil_the_batch(tmp_path):
    config = _config(loop=jaxleg.LoopConfig(n_steps=60, controller="ctc-paper"), legs=4, chunk=4)
    stats, timing = montecarlo.run_monte_carlo(config, P_NOM, REF, jaxleg.LoopSettings.default(p0=1e4), tmp_path,
                                                 progress=False)
    assert np.all(stats.diverged)
    assert np.all(np.isfinite(stats.tracking_rms)) and np.all(np.isfinite(stats.rel_error))
    summary = montecarlo.summarise(stats, config, jaxleg.LoopSettings.default(), timing, {})
    assert summary["converged_fraction"] == 0.0 and summary["final_rel_error"]["p50"] is None
    # a NaN leg in a batch is flagged and frozen; its neighbour's run is exactly its run alone
    loop = jaxleg.LoopConfig(n_steps=60)
    settings = jaxleg.LoopSettings.default(p0=1e4)
    theta0 = jnp.stack([jnp.full(5, jnp.nan), jnp.ones(5)])
    run = jax.vmap(lambda th: jaxleg.rollout(loop, P_NOM, P_NOM, REF, settings, jax.random.key(0), th))
    logs = run(theta0)
    alone = jaxleg.rollout(loop, P_NOM, P_NOM, REF, settings, jax.random.key(0), theta0[1])
    assert bool(logs.diverged[0, -1]) and not bool(logs.diverged[1, -1])
    assert np.all(np.isfinite(np.asarray(logs.q)))
    np.testing.assert_allclose(logs.q[1], alone.q, rtol=1e-12, atol=1e-14)  # batched code rounds differently


SHARDED = """
import json, sys, numpy as np, jax
jax.config.update("jax_enable_x64", True)
import jaxleg
from jaxleg import montecarlo
config = montecarlo.MonteCarloConfig.make(jaxleg.LoopConfig(n_steps=30), legs=10, spread=0.2, tol=0.05, chunk=8,
                                            seed=5, block=2, kernel=sys.argv[2], hold=10)
stats, _ = montecarlo.run_monte_carlo(config, jaxleg.LegParams.default(), jaxleg.default_multisine(),
    jaxleg.LoopSettings.default(p0=1e4), sys.argv[1], progress=False)
print(json.dumps({"devices": jax.device_count(), "theta": np.asarray(stats.rel_error).tolist()}))
"""


@pytest.mark.parametrize("kernel", [k if k != "pallas" else pytest.param(k, marks=pytest.mark.slow)
                                    for k in ("xla", "pallas")])  # pallas: 170 s here; "auto" is one of them
def test_sharded_over_4_cpu_devices_equals_one_device(tmp_path, kernel):
    results = []
    for count in (1, 4):
        env = {**os.environ, "XLA_FLAGS": f"--xla_force_host_platform_device_count={count}"}
        done = subprocess.run([sys.executable, "-c", SHARDED, str(tmp_path / str(count)), kernel],
                              capture_output=True, text=True, env=env, timeout=600)
        assert done.returncode == 0, done.stderr[-2000:]
        results.append(json.loads(done.stdout.strip().splitlines()[-1]))
    assert [r["devices"] for r in results] == [1, 4]
    # blocks of 2 legs: the same program per leg on one device or four, so bit for bit
    np.testing.assert_array_equal(results[0]["theta"], results[1]["theta"])


def test_config_is_grouped_and_reads_single_fields_through_its_groups():
    config = _config(block=1, mass_spread=0.1)
    assert config.population == jaxleg.montecarlo.Population(legs=6, spread=0.2, seed=3, mass_spread=0.1)
    assert config.convergence == jaxleg.montecarlo.Convergence(tol=0.05, hold=10)
    assert config.execution == jaxleg.montecarlo.Execution(chunk=2, block=1)
    assert (config.population.legs, config.convergence.tol, config.execution.block) == (6, 0.05, 1)
    assert config.replace(tol=0.1, kernel="pallas").convergence.tol == 0.1
    assert set(config.to_json()) == {"loop", "population", "convergence", "execution", "scenario"}
    with pytest.raises(ValueError, match="MonteCarloConfig.forgetting: no such setting"):
        config.replace(forgetting=0.99)  # a loop setting, not the Monte Carlo's
    with pytest.raises(AttributeError, match="trajectory"):
        config.trajectory


def test_finish_runs_while_the_folder_is_still_locked(tmp_path):
    """What the command writes after the statistics (summary.json, the plot) is written under the run's lock."""
    from jaxleg import _folder
    seen = []

    def finish(stats, timing):
        with pytest.raises(ValueError, match="in use by another Monte Carlo run"):
            with _folder.exclusive(tmp_path):
                pass
        seen.append((stats.convergence_time.shape, timing["kernel"]))
    montecarlo.run_monte_carlo(_config(legs=2, chunk=2), P_NOM, REF, jaxleg.LoopSettings.default(p0=1e4), tmp_path,
                                 progress=False, finish=finish)
    assert seen == [((2,), "xla")]
    with _folder.exclusive(tmp_path):  # released once the run returns
        pass


def test_base_parameters_are_all_identified_on_legs_of_other_masses(tmp_path):
    """params="base": every one of the 16 directions is well determined and converges, on legs whose masses and
    inertias differ from the nominal ones; the identified first moments are the legs' own; whether an estimate
    is one physical leg is not judged (base parameters fix no single leg's inertials)."""
    config = _config(legs=4, mass_spread=0.2, inertia_spread=0.2,
                     loop=jaxleg.LoopConfig(params="base", n_steps=300))
    settings = jaxleg.LoopSettings.default(p0=1e4)
    stats, timing = montecarlo.run_monte_carlo(config, P_NOM, REF, settings, tmp_path, progress=False)
    summary = montecarlo.summarise(stats, config, settings, timing, {}, montecarlo.read_well_determined(tmp_path),
                                   P_NOM)
    assert summary["truth"] == "exact" and summary["identifiability"]["well_determined"] == 16
    assert summary["converged_all_directions"] == summary["legs"] == 4
    assert float(np.max(stats.final_rel_error)) < 1e-6
    first_error = np.abs(np.asarray(stats.first_moment) - np.asarray(stats.true_first_moment))
    assert float(np.max(first_error)) < 1e-6  # kg m
    assert summary["nonphysical"] is None and "not judged" in montecarlo.format_summary(summary)
