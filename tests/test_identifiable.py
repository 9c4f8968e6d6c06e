"""The well-determined directions against independent constructions, and what the readouts mean physically."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxleg
from jaxleg import montecarlo, _scenarios

P_NOM = jaxleg.LegParams.default()
REF = jaxleg.default_multisine()
SETTINGS = jaxleg.LoopSettings.default(effects=jaxleg.PlantEffects.none(friction=0.2))


def _reference_rows(params):
    """The Lagrangian regressor (jax.jacfwd of L, not Newton-Euler) over one 2 s period, (200, 4, n), and qd."""
    t = jnp.arange(200) * 0.01
    ref = jax.vmap(REF)(t)
    basis = jaxleg.com_basis(P_NOM) if params == "com" else jnp.eye(20)
    y = jax.vmap(lambda q, qd, qdd: jaxleg.inertial_regressor(P_NOM, q, qd, qdd) @ basis)(ref.q, ref.qd, ref.qdd)
    return np.asarray(y), np.asarray(ref.qd)


@pytest.mark.parametrize("params", ["com", "inertial"])
def test_the_spectrum_is_the_information_matrix_s_eigen_decomposition(params):
    """Singular values: square roots of the eigenvalues of sum Y^T Y / K (numpy's eigh of the Lagrangian
    regressor's information); each direction an eigenvector of it, to sign."""
    loop = jaxleg.LoopConfig(params=params, n_steps=500)
    well = jaxleg.identification.well_determined(loop, P_NOM, REF, SETTINGS)
    y, _ = _reference_rows(params)
    info = np.einsum("kmi,kmj->ij", y, y) / y.shape[0]
    eig, vec = np.linalg.eigh(info)
    np.testing.assert_allclose(well.singular_values, np.sqrt(np.maximum(eig[::-1], 0)), rtol=1e-8,
                               atol=1e-7 * well.singular_values[0])
    strong = well.singular_values > 1e-3 * well.singular_values[0]
    overlap = np.abs(np.sum(well.directions[strong] * vec[:, ::-1].T[strong], axis=1))
    np.testing.assert_allclose(overlap, 1.0, atol=1e-6)
    assert well.period_s == 2.0 and well.cutoff == 0.01
    quintic = jaxleg.identification.well_determined(loop, P_NOM, jaxleg.default_quintic(5.0), SETTINGS)
    assert quintic.period_s == 5.0  # no period to repeat: the whole run
    np.testing.assert_array_equal(well.well_determined, np.flatnonzero(well.singular_values >= 0.01 * well.singular_values[0]))


def test_a_run_shorter_than_the_parameters_need_leaves_the_unseen_directions_at_zero():
    """3 control steps of the leg's 20 inertial parameters: 12 torque rows, so at least 8 directions no torque
    of the run sees. Every one of the 20 directions is reported (an orthonormal basis), the singular values the
    square roots of the information's eigenvalues as above, the unseen ones zero and never well determined."""
    loop = jaxleg.LoopConfig(params="inertial", n_steps=3)
    well = jaxleg.identification.well_determined(loop, P_NOM, REF, SETTINGS)
    assert well.singular_values.shape == (20,) and well.directions.shape == (20, 20)
    np.testing.assert_allclose(well.directions @ well.directions.T, np.eye(20), atol=1e-12)
    y, _ = _reference_rows("inertial")
    info = np.einsum("kmi,kmj->ij", y[:3], y[:3]) / 3
    np.testing.assert_allclose(well.singular_values, np.sqrt(np.maximum(np.linalg.eigvalsh(info)[::-1], 0)),
                               atol=1e-7 * well.singular_values[0])
    assert np.all(well.singular_values[12:] == 0) and np.all(well.well_determined < 12)


def test_with_friction_columns_the_spectrum_is_the_schur_complement_s():
    """The rigid-body information less what the friction columns can explain too: F_rr - F_rf F_ff^-1 F_fr."""
    loop = jaxleg.LoopConfig(params="com", n_steps=500, friction_columns=True)
    well = jaxleg.identification.well_determined(loop, P_NOM, REF, SETTINGS)
    y, qd = _reference_rows("com")
    v = float(SETTINGS.effects.friction_velocity)
    f = np.stack([np.concatenate([np.diag(w), np.diag(np.tanh(w / v)), np.eye(4)], axis=1) for w in qd])
    full = np.concatenate([y, f], axis=2)
    info = np.einsum("kmi,kmj->ij", full, full) / full.shape[0]
    schur = info[:5, :5] - info[:5, 5:] @ np.linalg.solve(info[5:, 5:], info[5:, :5])
    np.testing.assert_allclose(well.singular_values, np.sqrt(np.linalg.eigvalsh(schur)[::-1]), rtol=1e-6)
    plain = jaxleg.identification.well_determined(loop._replace(friction_columns=False), P_NOM, REF, SETTINGS)
    assert np.all(well.singular_values <= plain.singular_values * (1 + 1e-9))  # estimating more sees less


def test_the_paper_s_weak_direction_trades_the_lower_mass_against_the_upper_first_moment():
    """The weakest "com" direction below the cutoff; along it m1 c1z + m2 L1 (what a hip torque sees) stays put."""
    loop = jaxleg.LoopConfig(params="com", n_steps=500)
    well = jaxleg.identification.well_determined(loop, P_NOM, REF, SETTINGS)
    s = well.singular_values
    assert list(well.well_determined) == [0, 1, 2, 3] and s[4] / s[0] < 0.003 and s[3] / s[0] > 0.1
    pi = np.asarray(jaxleg.com_basis(P_NOM)) @ well.directions[4]
    length = float(P_NOM.upper_length)
    assert abs(pi[3] + length * pi[10]) < 0.01 * abs(pi[10])  # the lumped first moment does not move
    assert abs(pi[13]) < 0.01 * abs(pi[10])  # nor the lower link's
    from jaxleg import _identifiable  # the description names the traded parameters, not the unseen upper.m
    text = _identifiable.describe("com", P_NOM, well.directions[4])
    assert text.startswith("lower.m +0.54 kg, upper.mcz -0.217 kg m, upper.") and "upper.m " not in text, text
    seen = float(text.split("; ")[1].split(" of it")[0])  # nearly the m2 trade-off no motion identifies
    assert seen < 0.01


def test_the_first_moments_reported_are_identifiable_and_the_upper_mcz_alone_is_not():
    projector = np.asarray(jaxleg.make_truth(jaxleg.make_model("inertial", P_NOM)).projector)
    lumped, lower, alone = np.zeros(20), np.zeros(20), np.zeros(20)
    lumped[3], lumped[10] = 1.0, float(P_NOM.upper_length)
    lower[13] = alone[3] = 1.0
    for direction in (lumped, lower):
        np.testing.assert_allclose(projector @ direction, direction, atol=1e-9)
    assert np.linalg.norm(projector @ alone - alone) > 0.1


def test_the_well_determined_error_is_the_error_on_the_kept_directions():
    rng = np.random.default_rng(0)
    directions = np.linalg.qr(rng.normal(size=(5, 5)))[0].T
    well = jaxleg.identification.WellDetermined(np.array([5.0, 3, 1, 0.5, 0.001]), directions, 0.01, np.arange(4), 2.0)
    rows = well.weights()[:, None] * directions
    theta, weak = np.ones(5), directions[4]
    np.testing.assert_allclose(jaxleg.identification.well_determined_error(jnp.asarray(rows), theta + 0.3 * weak, theta), 0.0,
                               atol=1e-12)  # an error along the weak direction alone is not seen
    strong = theta + 0.02 * directions[0]
    np.testing.assert_allclose(jaxleg.identification.well_determined_error(jnp.asarray(rows), strong, theta),
                               0.02 / np.linalg.norm(directions[:4] @ theta), rtol=1e-12)


def test_a_leg_wrong_only_along_the_weak_direction_converges_there_and_not_on_all_directions():
    loop = jaxleg.LoopConfig(n_steps=200)
    well = jaxleg.identification.well_determined(loop, P_NOM, REF, SETTINGS)
    config = montecarlo.MonteCarloConfig.make(loop, legs=1, spread=0.2, tol=0.05, chunk=1, hold=100)
    k = 200
    theta_hat = jnp.tile(jnp.ones(5) + 0.5 * jnp.asarray(well.directions[4]), (k, 1))
    q = jnp.zeros((k, 4))
    log = jaxleg.Log(t=jnp.arange(k) * 0.01, q=q, qd=q, qdd=q, q_ref=q, tau=q, theta_hat=theta_hat,
                     theta_true=jnp.ones((k, 5)), trace_p=q[:, 0], pred_error=q[:, 0],
                     rel_error=jnp.full(k, 0.5 / np.sqrt(5.0)), physical=jnp.ones(k, bool),
                     diverged=jnp.zeros(k, bool))
    stats = montecarlo.leg_stats(log, P_NOM, P_NOM, config, well)
    assert float(stats.convergence_time) == 0.0 and np.isinf(stats.convergence_time_all_directions)
    np.testing.assert_allclose(stats.final_well_determined_error, 0.0, atol=1e-12)


def test_fractions_print_two_significant_digits_and_never_a_converged_leg_as_zero():
    fmt = montecarlo.format_fraction
    assert [fmt(x) for x in (0.0, 1.0, 0.00023, 0.99977, 0.332, 0.5, 0.016)] == [
        "0", "1", "0.00023", "0.99977", "0.33", "0.50", "0.016"]
    assert fmt(1 / 16384) == "0.000061" and fmt(2 / 16384) == "0.00012" and fmt(16383 / 16384) == "0.999939"
    lo, hi = montecarlo.wilson_interval(0, 16384)
    assert fmt(hi) == "0.00023"
    for n in (1, 7, 256, 16384, 65536):  # the closed form's ends at p = 0 and p = 1 are exactly 0 and 1
        assert montecarlo.wilson_interval(0, n)[0] == 0.0 and montecarlo.wilson_interval(n, n)[1] == 1.0
        assert fmt(montecarlo.wilson_interval(n, n)[1]) == "1"


def test_the_realistic_scenario_s_values_follow_from_their_sources():
    """docs: ODRI Solo's joint encoder, its velocity differenced over a control period, the Mini Cheetah's joint
    friction taken unscaled because this leg's peak torque on the default multi-sine is within its actuator's."""
    realistic = _scenarios.scenario("realistic")
    count = 2 * np.pi / (5000 * 4 * 9)
    np.testing.assert_allclose(count, 3.5e-5, rtol=0.01)
    assert f"{count / np.sqrt(12):.1e}" == f"{realistic.q_noise:.1e}" == "1.0e-05"
    assert f"{np.sqrt(2) * realistic.q_noise / 0.01:.1e}" == f"{realistic.qd_noise:.1e}" == "1.4e-03"
    assert (realistic.friction, realistic.damping) == (0.2, 0.01)
    t = jnp.arange(200) * 0.01
    ref = jax.vmap(REF)(t)
    tau = jax.vmap(lambda q, qd, qdd: jaxleg.inverse_dynamics(P_NOM, q, qd, qdd))(ref.q, ref.qd, ref.qdd)
    peak = float(jnp.max(jnp.abs(tau)))
    assert f"{peak:.1f}" == "13.3" and peak < 17.0
