"""Monte Carlo driver: statistics on known cases, resume, refusal, sharding, divergence."""

import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxleg
from jaxleg import _monte_carlo

P_NOM = jaxleg.LegParams.default()
REF = jaxleg.default_multisine()


def _config(**overrides):
    values = dict(loop=jaxleg.LoopConfig(n_steps=40), trajectory="multisine", legs=6, spread=0.2, forgetting=1.0,
                  tol=0.05, chunk=2, dtype="float64", seed=3)
    values.update(overrides)
    return _monte_carlo.MonteCarloConfig(**values)


def _synthetic_log(rel_error, diverged=False):
    k = len(rel_error)
    t = jnp.arange(k) * 0.01
    q = jnp.zeros((k, 4))
    return jaxleg.Log(t=t, q=q + 0.1, qd=q, qdd=q, q_ref=q, tau=q, theta_hat=jnp.full((k, 2), 1.1),
                      theta_true=jnp.ones((k, 2)), trace_p=t, pred_error=t, rel_error=jnp.asarray(rel_error),
                      physical=jnp.arange(k) >= 10, diverged=jnp.full(k, diverged))


def test_leg_stats_on_a_synthetic_log_with_known_answers():
    # above tol, dips below, rises again at step 3, then below from step 4 on: converged at 0.04 s
    stats = _monte_carlo.leg_stats(_synthetic_log([0.5, 0.01, 0.02, 0.2, 0.04, 0.03, 0.01] + [0.001] * 193),
                                   0.05, 0.01)
    np.testing.assert_allclose(stats.convergence_time, 0.04)
    np.testing.assert_allclose(stats.tracking_rms, 0.1)
    np.testing.assert_allclose(stats.final_error_per_param, [0.1, 0.1])
    np.testing.assert_allclose(stats.nonphysical_fraction, 10 / 200)
    never = _monte_carlo.leg_stats(_synthetic_log([0.5] * 10 + [0.01] * 189 + [0.06]), 0.05, 0.01)
    assert np.isinf(never.convergence_time)
    always = _monte_carlo.leg_stats(_synthetic_log([0.01] * 200), 0.05, 0.01)
    assert float(always.convergence_time) == 0.0
    broken = _monte_carlo.leg_stats(_synthetic_log([0.01] * 200, diverged=True), 0.05, 0.01)
    assert np.isinf(broken.convergence_time) and bool(broken.diverged)


def test_summary_keeps_diverged_legs_apart():
    n = 5
    stats = _monte_carlo.LegStats(
        rel_error=np.ones((n, 3)), final_error_per_param=np.ones((n, 2)),
        final_rel_error=np.array([1e-6, 2e-6, 3e-6, 4e-6, np.nan]),
        convergence_time=np.array([0.1, 0.2, 0.3, np.inf, np.inf]), tracking_rms=np.full(n, 1e-3),
        nonphysical_fraction=np.array([0.0, 0.5, 0.0, 0.0, 1.0]), diverged=np.array([False, False, False, False, True]))
    summary = _monte_carlo.summarise(stats, _config(legs=n), jaxleg.LoopSettings.default(),
                                     {"compile_s": 1.0, "run_s": 2.0, "plant_steps": 10}, {"jax": jax.__version__})
    assert summary["diverged"] == 1 and summary["legs"] == n
    assert summary["converged_fraction"] == 0.75  # 3 of the 4 legs that did not diverge
    assert summary["final_rel_error"]["max"] == 4e-6
    np.testing.assert_allclose(summary["convergence_time_s"]["p50"], 0.2)
    assert summary["nonphysical"] == {"legs_fraction": 0.25, "steps_fraction": 0.125}  # of the 4 that did not diverge
    for key in ("config", "convergence_time_s", "final_rel_error_per_param", "tracking_rms", "plant_steps_per_s",
                "compile_s", "run_s", "devices", "dtype", "seed", "versions"):
        assert key in summary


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
        _monte_carlo.run_monte_carlo(config, P_NOM, REF, settings, tmp_path / "a", progress=False,
                                     after_write=interrupt)
    written = sorted(p.name for p in (tmp_path / "a").glob("*.npz"))
    expected = ["chunk_00000.npz", "piece_00001_000.npz"] if time_chunk else ["chunk_00000.npz", "chunk_00001.npz"]
    assert written == expected  # only the piece in flight was lost
    assert not list((tmp_path / "a").glob(".*tmp"))  # no half-written files
    resumed, timing = _monte_carlo.run_monte_carlo(config, P_NOM, REF, settings, tmp_path / "a", progress=False)
    remaining = 2 * 40 + 2 * 20 if time_chunk else 2 * 40  # legs x control steps still to run
    assert timing["plant_steps"] == remaining * 10
    whole, _ = _monte_carlo.run_monte_carlo(config, P_NOM, REF, settings, tmp_path / "b", progress=False)
    for field in _monte_carlo.LegStats._fields:
        np.testing.assert_array_equal(getattr(resumed, field), getattr(whole, field), err_msg=field)
    assert np.all(whole.final_rel_error < whole.rel_error[:, 0])  # the statistics say something
    assert sorted(p.name for p in (tmp_path / "a").glob("*.npz")) == [f"chunk_0000{i}.npz" for i in range(3)]
    with pytest.raises(ValueError, match="another configuration"):
        _monte_carlo.run_monte_carlo(config._replace(spread=0.3), P_NOM, REF, settings, tmp_path / "a",
                                     progress=False)
    with pytest.raises(ValueError, match=r"settings\['p0'\]|p0"):
        _monte_carlo.run_monte_carlo(config, P_NOM, REF, settings._replace(p0=jnp.asarray(1e5)), tmp_path / "a",
                                     progress=False)


def test_time_chunks_give_the_statistics_of_the_whole_run(tmp_path):
    settings = jaxleg.LoopSettings.default(p0=1e4, q_noise=1e-4)
    pieces, _ = _monte_carlo.run_monte_carlo(_config(time_chunk=10), P_NOM, REF, settings, tmp_path / "a",
                                             progress=False)
    whole, _ = _monte_carlo.run_monte_carlo(_config(), P_NOM, REF, settings, tmp_path / "b", progress=False)
    for field in _monte_carlo.LegStats._fields:
        np.testing.assert_allclose(getattr(pieces, field), getattr(whole, field), rtol=1e-8, err_msg=field)
    # and both agree with leg_stats of the leg's own full rollout
    legs = jaxleg.perturb(jax.random.key(3), P_NOM, 6, com_spread=0.2)
    leg = jax.tree.map(lambda x: x[4], legs)
    key = jax.random.fold_in(jax.random.fold_in(jax.random.key(3), 1), 4)
    log = jaxleg.rollout(jaxleg.LoopConfig(n_steps=40), leg, P_NOM, REF, settings, key)
    alone = _monte_carlo.leg_stats(log, 0.05, 0.01)
    for field in _monte_carlo.LegStats._fields:
        np.testing.assert_allclose(getattr(whole, field)[4], getattr(alone, field), rtol=1e-8, err_msg=field)


def test_mjx_plant_monte_carlo_equals_the_jax_plants(tmp_path):
    settings = jaxleg.LoopSettings.default(p0=1e4)
    config = _config(loop=jaxleg.LoopConfig(n_steps=20), legs=2, chunk=2)
    on_jax, _ = _monte_carlo.run_monte_carlo(config, P_NOM, REF, settings, tmp_path / "jax", progress=False)
    mjx_config = config._replace(loop=config.loop._replace(plant="mjx"))
    on_mjx, _ = _monte_carlo.run_monte_carlo(mjx_config, P_NOM, REF, settings, tmp_path / "mjx", progress=False)
    for field in ("rel_error", "final_rel_error", "tracking_rms"):
        np.testing.assert_allclose(getattr(on_mjx, field), getattr(on_jax, field), rtol=1e-6, err_msg=field)


def test_bad_monte_carlo_config_is_refused_naming_the_field(tmp_path):
    for field, value in (("time_chunk", 15), ("block", 3), ("legs", 0), ("distribution", "cauchy")):
        with pytest.raises(ValueError, match=f"MonteCarloConfig.{field}"):
            _monte_carlo.run_monte_carlo(_config(**{field: value}), P_NOM, REF, jaxleg.LoopSettings.default(),
                                         tmp_path, progress=False)


def test_divergent_legs_do_not_spoil_the_batch(tmp_path):
    config = _config(loop=jaxleg.LoopConfig(n_steps=60, controller="ctc-paper"), legs=4, chunk=4)
    stats, _ = _monte_carlo.run_monte_carlo(config, P_NOM, REF, jaxleg.LoopSettings.default(p0=1e4), tmp_path,
                                            progress=False)
    assert np.all(stats.diverged)
    assert np.all(np.isfinite(stats.tracking_rms)) and np.all(np.isfinite(stats.rel_error))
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
from jaxleg import _monte_carlo
config = _monte_carlo.MonteCarloConfig(loop=jaxleg.LoopConfig(n_steps=30), trajectory="multisine", legs=10,
    spread=0.2, forgetting=1.0, tol=0.05, chunk=8, dtype="float64", seed=5, block=2, kernel=sys.argv[2])
stats, _ = _monte_carlo.run_monte_carlo(config, jaxleg.LegParams.default(), jaxleg.default_multisine(),
    jaxleg.LoopSettings.default(p0=1e4), sys.argv[1], progress=False)
print(json.dumps({"devices": jax.device_count(), "theta": np.asarray(stats.rel_error).tolist()}))
"""


@pytest.mark.parametrize("kernel", _monte_carlo.KERNELS)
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
