"""Differentiable tuning: gradients against finite differences, tuning lowers the loss, held-out legs, limits."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxleg
from jaxleg import cli

P_NOM = jaxleg.LegParams.default()
REF = jaxleg.default_multisine()
SETTINGS = jaxleg.LoopSettings.default(p0=1e6, q_noise=1e-4, qd_noise=1e-3)
CONFIG = jaxleg.tuning.TuneConfig(loop=jaxleg.LoopConfig(n_steps=30))  # what `tune --duration 0.3` trains on
LEGS, KEYS = jaxleg.tuning.training_legs(P_NOM, 2, 0.3, 0)


@pytest.mark.slow  # 200 s; `tune`'s command test checks the same gradient on its own run
def test_gradient_through_the_closed_loop_matches_central_differences():
    error = jaxleg.tuning.grad_check(CONFIG, P_NOM, REF, SETTINGS, LEGS, KEYS)
    assert error <= 1e-4, error
    _, grad = jaxleg._tuning._value_and_grad(jaxleg.tuning.tunable_from(REF, SETTINGS), CONFIG, P_NOM, REF, SETTINGS,
                                             LEGS, KEYS)
    leaves = jax.tree.leaves(grad)
    assert all(np.all(np.isfinite(g)) for g in leaves)
    assert all(np.any(g != 0) for g in leaves)  # every tuned quantity moves the loss


@pytest.mark.slow  # 71 s; notebook 03 checks the tracking loss's gradient and runs this tuning
def test_information_gradient_and_tuning_lowers_the_loss():
    config = CONFIG._replace(loss="information")
    assert jaxleg.tuning.grad_check(config, P_NOM, REF, SETTINGS, LEGS, KEYS) <= 1e-4
    result = jaxleg.tuning.tune(config, P_NOM, REF, SETTINGS, LEGS, KEYS, iters=8, learning_rate=0.01, progress=False)
    assert result.losses.shape == (9,)
    assert result.losses.min() < result.losses[0] - 0.05
    best = jaxleg.tuning.information_loss(config, P_NOM, result.reference) + config.limit_weight * \
        jaxleg._tuning.limit_penalty(config, result.reference)
    np.testing.assert_allclose(best, result.losses.min(), rtol=1e-9)  # it returns the best iterate


def test_information_loss_is_the_regressors_log_det():
    """Against an independent computation: numpy's eigenvalues of the stacked regressor's Gram matrix."""
    config = CONFIG._replace(loss="information")
    model = jaxleg.make_model("com", P_NOM)
    t = np.arange(30) * 0.01
    y = np.concatenate([np.asarray(jaxleg.regressor(model, *REF(ti))) for ti in t])
    eig = np.linalg.eigvalsh(y.T @ y / len(t))
    rank = np.sum(eig > eig.max() * 1e-10)
    expected = -np.mean(np.log(np.sort(eig)[-rank:]))
    np.testing.assert_allclose(jaxleg.tuning.information_loss(config, P_NOM, REF), expected, rtol=1e-8)


def test_limits_hold_for_a_tuned_reference():
    wild = jaxleg.tuning.tunable_from(REF, SETTINGS)._replace(sin_coef=REF.sin_coef * 40.0)
    ref, settings = jaxleg.tuning.apply(wild, REF, SETTINGS)
    t = jnp.linspace(0.0, 4.0, 801)
    q = np.asarray(jax.vmap(ref)(t).q)
    assert np.all(q >= np.asarray(REF.lower) - 1e-12) and np.all(q <= np.asarray(REF.upper) + 1e-12)
    assert jaxleg._tuning.limit_penalty(CONFIG, ref) > 0  # too fast: the loss is told
    assert 0.95 < float(settings.estimator.forgetting) <= 1.0 and float(settings.estimator.p0) > 0


def test_tune_command_evaluates_on_held_out_legs(tmp_path, capsys):
    out = tmp_path / "tune"
    cli.main(["tune", "--legs", "2", "--iters", "2", "--duration", "0.3", "--heldout", "4", "--eval-duration",
               "0.5", "--hold", "0.2", "--scenario", "ideal", "--out", str(out)])
    assert (f"jaxleg tune: kernel xla (the vmapped loop): the Pallas kernels run on GPUs, this is "
            f"{jax.default_backend()}") in capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    for key in ("loss_initial", "loss_final", "grad_check_rel_error", "tuned", "heldout", "versions"):
        assert key in summary
    assert summary["grad_check_rel_error"] <= 1e-4
    assert summary["loss_final"] < summary["loss_initial"]  # tuning through the closed loop lowers its loss
    for variant in ("before", "after", "quintic", "information"):
        assert {"converged_fraction", "median_convergence_time_s"} <= set(summary["heldout"][variant])
    train = jaxleg.tuning.training_legs(P_NOM, 2, 0.3, summary["training_seed"])[0]
    held = jaxleg.perturb(jax.random.key(summary["heldout_seed"]), P_NOM, 4, com_spread=0.3)
    assert not np.any(np.isclose(np.asarray(train.com)[:, None], np.asarray(held.com)[None]).all(axis=(2, 3)))
    assert (out / "tune.png").stat().st_size > 10_000


@pytest.mark.parametrize("argv, option", [(["--iters", "-1"], "--iters"), (["--legs", "0"], "--legs"),
                                          (["--lr", "0"], "--lr"), (["--heldout", "x"], "--heldout")])
def test_bad_tune_options_are_refused(argv, option, capsys):
    with pytest.raises(SystemExit):
        cli.main(["tune", *argv])
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and option in err


def test_a_held_out_folder_that_is_a_link_is_refused_and_its_target_untouched(tmp_path):
    target = tmp_path / "elsewhere"
    target.mkdir()
    (target / "result.txt").write_text("keep me\n")
    out = tmp_path / "tune"
    out.mkdir()
    (out / "heldout_before").symlink_to(target)
    config = jaxleg.montecarlo.MonteCarloConfig.make(jaxleg.LoopConfig(n_steps=20), legs=2, spread=0.2, tol=0.05, chunk=2, hold=10)
    variants = {"before": (jaxleg.default_multisine(), jaxleg.LoopSettings.default())}
    with pytest.raises(ValueError, match="heldout_before is a symbolic link; nothing is written through one"):
        jaxleg.tuning.evaluate_heldout(config, P_NOM, variants, out)
    assert (target / "result.txt").read_text() == "keep me\n" and sorted(p.name for p in target.iterdir()) == [
        "result.txt"]


@pytest.mark.slow  # 330 s on this CPU: the gradient through a 5-joint tree's loop compiled; the leg's is above
def test_tune_command_takes_a_robot_from_its_file(tmp_path, capsys):
    """tune --robot: a branched MJCF tree's default excitation and gains tuned on its base parameters, the gradient
    checked, the held-out table without the leg's quintic."""
    from test_robot import BRANCHED
    (tmp_path / "branched.xml").write_text(BRANCHED)
    out = tmp_path / "tune"
    cli.main(["tune", "--robot", str(tmp_path / "branched.xml"), "--legs", "2", "--iters", "2", "--duration", "0.3",
              "--heldout", "4", "--eval-duration", "0.5", "--hold", "0.2", "--scenario", "ideal", "--out", str(out)])
    assert "2 training branched robots (5 joints)" in capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    assert summary["config"]["params"] == "base" and summary["grad_check_rel_error"] <= 1e-4
    assert summary["loss_final"] <= summary["loss_initial"]
    assert set(summary["heldout"]) == {"before", "after", "information"}
    assert np.asarray(summary["tuned"]["sin_coef"]).shape[0] == 5  # one row of coefficients a joint
