"""Joint-torque controllers built on the model's inverse dynamics with estimated parameters.

Each controller (``Controller``, built by a factory) is a pure function of the
model (``Model``: the nominal leg's lengths and gravity plus the map theta ->
inertial parameters), the estimate theta_hat, the gains, the measured state, the
reference, the time and the hold period. Torques in N m.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from jaxleg import _base, _inertia, _linalg, _newton_euler, _regressors
from jaxleg._dims import LEG
from jaxleg._params import LegParams
from jaxleg._robot import RobotParams
from jaxleg._trajectories import Reference
from jaxleg._types import ComDistances, Joints, Regressor, Theta

CONTROLLERS = ("ctc", "ctc-paper", "pd-gravity", "slotine-li")
PARAMETRISATIONS = ("com", "inertial", "base")


class Gains(NamedTuple):
    """Diagonal feedback gains, acceleration level."""

    kp: jax.Array  # (4,) 1/s^2
    kd: jax.Array  # (4,) 1/s
    torque_limit: jax.Array  # (4,) N m; inf for none

    @classmethod
    def default(cls, dtype=None, joints: int = LEG.joints) -> "Gains":
        """kp = 100 1/s^2, kd = 20 1/s: a critically damped 10 rad/s error response, no torque limit; (joints,)."""
        full = lambda value: jnp.full(joints, value, dtype)
        return cls(full(100.0), full(20.0), full(jnp.inf))


class Model(NamedTuple):
    """The controller's model: pi = basis @ theta for the parametrisation in use."""

    p_nom: LegParams  # nominal leg: its lengths and gravity are taken as known
    basis: jax.Array  # (20, n): identity for "inertial", com_basis(p_nom) for "com", base_selection() for "base"


def make_model(params: str, p_nom: LegParams) -> Model:
    """The model for parametrisation ``params`` ("com": the paper's 5, "inertial": the 20, "base": the 16 base
    parameters, the combinations of the 20 that joint torques identify, ``jaxleg.BASE_NAMES``). A ``RobotParams``
    p_nom: "inertial" or "base", the robot's own."""
    if isinstance(p_nom, RobotParams):
        return _robot_model(params, p_nom)
    if params == "com":
        return Model(p_nom, _regressors.com_basis(p_nom))
    if params == "inertial":
        return Model(p_nom, jnp.eye(_inertia.N_INERTIAL, dtype=p_nom.mass.dtype))
    if params == "base":
        return Model(p_nom, _regressors.base_selection(p_nom.mass.dtype))
    raise ValueError(f"params = {params!r}; expected one of {PARAMETRISATIONS}")


def _robot_params_error(params: str, p: RobotParams) -> ValueError:
    return ValueError(f"params = {params!r} for the robot {p.robot.name!r}; expected 'inertial' or 'base' (the CoM "
                      "parametrisation is the paper's leg's)")


def _robot_model(params: str, p: RobotParams) -> Model:
    """A robot's model: "inertial" (its 10 nbody parameters) or "base" (its regrouped base parameters)."""
    eye = jnp.eye(10 * p.robot.nbody, dtype=p.pi.dtype)
    if params == "inertial":
        return Model(p, eye)
    if params == "base":
        return Model(p, eye[:, list(_base.loop_base(p.robot, p.pi.dtype).independent)])
    raise _robot_params_error(params, p)


def nominal_theta(params: str, p_nom: LegParams) -> Theta:
    """theta of the nominal leg: ones (5,) for "com", inertial_parameters(p_nom) (20,) for "inertial", their base
    parameters base_map(p_nom) @ inertial_parameters(p_nom) (16,) for "base"."""
    if isinstance(p_nom, RobotParams):
        if params not in ("inertial", "base"):
            raise _robot_params_error(params, p_nom)
        pi = p_nom.pi
        return pi.ravel() if params == "inertial" else _base.loop_base(p_nom.robot, pi.dtype).combine(pi)
    if params == "com":
        return jnp.ones(_regressors.N_COM, p_nom.mass.dtype)
    if params == "base":
        return _linalg.matmul(_regressors.base_map(p_nom), _inertia.inertial_parameters(p_nom))
    if params == "inertial":
        return _inertia.inertial_parameters(p_nom)
    raise ValueError(f"params = {params!r}; expected one of {PARAMETRISATIONS}")


def com_distances(params: str, p_nom: LegParams, theta: Theta) -> ComDistances:
    """The CoM distances (Lc1, Lc2) along each link, (2,) m, that an estimate theta of parametrisation params means:
    each link's estimated first moment m_i c_i,z over its nominal mass m_i,nom.

    "com": theta = theta'(p) / theta'(p_nom), so Lc_i = theta_b Lc1_nom and theta_d Lc2_nom.
    "inertial": theta's m c_z over p_nom's mass, not over theta's own m: joint torques fix
    first moments but no link's mass on its own (link 1 turns about the fixed hip, so m1
    moves no joint, and m2 trades off against link 1's first moment and inertia). A leg whose
    masses differ from the nominal ones therefore keeps a CoM error |Lc (m / m_nom - 1)| even
    with exact first moments: the Monte Carlo reports that floor beside it. "base": the identified first
    moments (upper.mcz + L1 lower.m and lower.mcz), the lower link's nominal mass taken out of the upper one,
    over the nominal masses. Extra trailing entries of theta (friction columns) are ignored.
    """
    if params == "com":
        return jnp.stack([theta[1], theta[3]]) * p_nom.com[:, 2]
    if params == "inertial":
        return jnp.stack([theta[3], theta[13]]) / p_nom.mass
    if params == "base":
        upper, lower = _regressors.BASE_NAMES.index("upper.mcz + L1 lower.m"), _regressors.BASE_NAMES.index("lower.mcz")
        return jnp.stack([theta[upper] - p_nom.upper_length * p_nom.mass[1], theta[lower]]) / p_nom.mass
    raise ValueError(f"params = {params!r}; expected one of {PARAMETRISATIONS}")


def first_moments(p: LegParams, pi) -> jax.Array:
    """The first moments the joint torques identify, (2,) kg m, of inertial parameters pi (20,) on p's lengths.

    Upper: m1 c1,z + m2 L1, link 1's first moment about the hip with the lower link's mass at the
    knee (a torque about the hip sees only that sum). Lower: m2 c2,z, about the knee.
    """
    return jnp.stack([pi[3] + p.upper_length * pi[10], pi[13]])


def regressor(model: Model, q: Joints, qd: Joints, qdd: Joints) -> Regressor:
    """Y (4, n) with tau = Y theta under the model.

    The torque is linear in theta, so column j is the torque of theta = e_j: one
    Newton-Euler pass per column of the basis (5 for "com", not the 20 of pi).
    """
    return _newton_euler.torque_columns(model.p_nom, model.basis, q, qd, qdd)


def model_torque(model: Model, theta: Theta, q: Joints, qd: Joints, qdd: Joints) -> Joints:
    """Y(q, qd, qdd) theta, by one Newton-Euler pass (no regressor needed), (4,) N m."""
    return _newton_euler.inverse_dynamics_pi(model.p_nom, _linalg.matmul(model.basis, theta), q, qd, qdd)


def slotine_li_signals(gains: Gains, q, qd, ref: Reference):
    """(qd_r, qdd_r, s) of Slotine and Li: s = de + Lambda e with e = q - q_ref, Lambda = kp / kd (1/s).

    qd_r = qd_ref - Lambda e and qdd_r = qdd_ref - Lambda de are the reference
    velocity and acceleration, s = qd - qd_r the sliding variable (rad/s).
    """
    lam = gains.kp / gains.kd
    e, de = q - ref.q, qd - ref.qd
    return ref.qd - lam * e, ref.qdd - lam * de, de + lam * e


def slotine_li_torque(model: Model, theta, q, qd, qd_r, qdd_r) -> jax.Array:
    """M(q) qdd_r + C(q, qd) qd_r + G(q) under theta, with C in the Christoffel form, (4,) N m.

    Three Newton-Euler passes: the Christoffel C(q, x) y is symmetric in x and y,
    so C(q, qd) qd_r = [c(qd + qd_r) - c(qd - qd_r)] / 4 with c(v) = C(q, v) v, the
    velocity torque Newton-Euler computes (the polarization identity).
    """
    pi = _linalg.matmul(model.basis, theta)
    rnea = lambda v, a: _newton_euler.inverse_dynamics_pi(model.p_nom, pi, q, v, a)
    zero = jnp.zeros_like(q)
    return rnea(zero, qdd_r) + 0.25 * (rnea(qd + qd_r, zero) - rnea(qd - qd_r, zero))


def slotine_li_regressor(model: Model, q, qd, qd_r, qdd_r) -> jax.Array:
    """Y (4, n) with Y theta = slotine_li_torque(theta, ...), exact (linear in theta)."""
    zero = jnp.zeros(model.basis.shape[1], q.dtype)
    return jax.jacfwd(lambda theta: slotine_li_torque(model, theta, q, qd, qd_r, qdd_r))(zero)


def _no_signals(model, gains, q, qd, ref, hold, measurement):
    return measurement


class Controller(NamedTuple):
    """A joint-torque law: ``torque(model, theta_hat, gains, q, qd, reference, t, hold) -> tau`` (4,) N m.

    model and theta_hat: the controller's model and its estimate; q, qd: the
    measured state at time t (s); reference: the trajectory (``reference(t)``);
    hold: the zero-order-hold period (s) the torque is held over. Built by the
    factories ``ctc``, ``ctc_paper``, ``pd_gravity`` and ``slotine_li_control``
    (or ``make_controller`` by name); every torque is clipped to +-gains.torque_limit.

    ``signals(model, gains, q, qd, ref, hold, measurement) -> measurement`` adds what
    the controller's own adaptation law reads to a step's ``Measurement`` (Slotine and
    Li's regressor and sliding variable at the measured state and ``ref = reference(t)``);
    the other controllers return it unchanged.
    """

    torque: Callable
    signals: Callable = _no_signals


def _clipped(law: Callable, signals: Callable = _no_signals) -> Controller:
    def torque(model, theta_hat, gains, q, qd, reference, t, hold):
        tau = law(model, theta_hat, gains, q, qd, reference, t, hold)
        return jnp.clip(tau, -gains.torque_limit, gains.torque_limit)
    return Controller(torque, signals)


def ctc(hold_compensation: bool = True) -> Controller:
    """Computed torque, tau = M_hat(q) v + C_hat qd + G_hat with v = qdd_ref + kd (qd_ref - qd) + kp (q_ref - q).

    With ``hold_compensation`` the same law is evaluated at the middle of the
    zero-order hold instead: at the state predicted there, q + qd hold/2 + v hold^2/8
    and qd + v hold/2, against the reference at t + hold/2. Holding a torque
    computed for the hold's start lags the gravity and Coriolis torques by half
    a period, which dominates the tracking error at 100 Hz; the mid-point
    evaluation cancels that lag to first order.
    """
    def law(model, theta_hat, gains, q, qd, reference, t, hold):
        ref = reference(t)
        v = ref.qdd + gains.kd * (ref.qd - qd) + gains.kp * (ref.q - q)
        if hold_compensation:
            ref_mid = reference(t + 0.5 * hold)
            q, qd = q + 0.5 * hold * qd + 0.125 * hold**2 * v, qd + 0.5 * hold * v
            v = ref_mid.qdd + gains.kd * (ref_mid.qd - qd) + gains.kp * (ref_mid.q - q)
        return model_torque(model, theta_hat, q, qd, v)
    return _clipped(law)


def ctc_paper() -> Controller:
    """The paper's form as written, tau = Phi'(q + kp e, qd + kd de, qdd_ref) theta_hat, e = q_ref - q.

    The model evaluated at a shifted state; it has no explicit feedback term
    (see the docs' closed-loop page, "What the paper's controller form does", for when it tracks).
    """
    def law(model, theta_hat, gains, q, qd, reference, t, hold):
        ref = reference(t)
        return model_torque(model, theta_hat, q + gains.kp * (ref.q - q), qd + gains.kd * (ref.qd - qd), ref.qdd)
    return _clipped(law)


def pd_gravity(inertia=None) -> Controller:
    """tau = K_P e + K_D de + G_hat(q): PD plus the estimated gravity torque.

    By default K_P = P M_nom(q) P and K_D = D M_nom(q) D (N m/rad, N m s/rad) with P = diag(kp)^(1/2),
    D = diag(kd)^(1/2) and M_nom(q) the nominal mass matrix at the measured state: symmetric positive definite,
    and every mode of the arm gets the acceleration-level gains (Slotine-Li's K_D is built alike). inertia (nv,)
    kg m^2 instead gives constant diagonal gains, inertia kp and inertia kd. On M's diagonal at the reference's
    start the leg diverged in the realistic scenario and the Panda in the ideal one (tests/test_closed_loop.py,
    tests/test_robot_loop.py): a coupled joint feels far less inertia than its diagonal entry, so the 100 Hz
    hold over-drives it.
    """
    def law(model, theta_hat, gains, q, qd, reference, t, hold):
        ref = reference(t)
        zero = jnp.zeros_like(q)
        e, de = ref.q - q, ref.qd - qd
        if inertia is None:
            m = _newton_euler.mass_matrix_ne(model.p_nom, q)
            p, d = jnp.sqrt(gains.kp), jnp.sqrt(gains.kd)
            feedback = p * _linalg.matmul(m, p * e) + d * _linalg.matmul(m, d * de)
        else:
            feedback = inertia * (gains.kp * e + gains.kd * de)
        return feedback + model_torque(model, theta_hat, q, zero, zero)
    return _clipped(law)


def _slotine_li_signals(model, gains, q, qd, ref, hold, measurement):
    """The tracking regressor and sliding variable at the measured state; the tracking term adapts the rigid-body
    parameters only (zero columns for the friction ones, which learn from the regression pair: "composite")."""
    qd_r, qdd_r, s = slotine_li_signals(gains, q, qd, ref)
    y = slotine_li_regressor(model, q, qd, qd_r, qdd_r)
    width = measurement.regressor.shape[1] - y.shape[1]
    y = jnp.concatenate([y, jnp.zeros((y.shape[0], width), y.dtype)], axis=1)
    return measurement._replace(tracking_regressor=y, sliding=s, dt=hold)


def slotine_li_control() -> Controller:
    """Slotine and Li: tau = Y(q, qd, qd_r, qdd_r) theta_hat - K_D s (see ``slotine_li_signals``).

    K_D = D M_nom(q) D (N m s/rad) with D = diag(kd)^(1/2) and M_nom(q) the
    nominal leg's mass matrix at the measured state: symmetric positive
    definite, as the Lyapunov argument asks, and scaled to the inertia it acts
    on in every configuration (a constant K_D sized at the start over-drives the
    z-hip where its inertia is small, and under the 100 Hz hold with velocity
    noise that oscillation grew in 13 of 32 perturbed legs; its diagonal alone
    diverged in all 32). Its adaptation law is the "slotine-li" or "composite" estimator.
    """
    def law(model, theta_hat, gains, q, qd, reference, t, hold):
        qd_r, qdd_r, s = slotine_li_signals(gains, q, qd, reference(t))
        root = jnp.sqrt(gains.kd)
        damping = root * _linalg.matmul(_newton_euler.mass_matrix_ne(model.p_nom, q), root * s)
        return slotine_li_torque(model, theta_hat, q, qd, qd_r, qdd_r) - damping
    return _clipped(law, _slotine_li_signals)


def make_controller(name: str, *, hold_compensation: bool = True, inertia=None) -> Controller:
    """The controller called ``name`` (one of CONTROLLERS): "ctc" takes hold_compensation, "pd-gravity" inertia
    (see ``pd_gravity``)."""
    factories = {"ctc": lambda: ctc(hold_compensation), "ctc-paper": ctc_paper,
                 "pd-gravity": lambda: pd_gravity(inertia), "slotine-li": slotine_li_control}
    if name not in factories:
        raise ValueError(f"controller = {name!r}; expected one of {CONTROLLERS}")
    return factories[name]()


# What the closed loop builds each controller from: its model, the reference and the hold-compensation switch.
_LOOP_FACTORIES = {
    "ctc": lambda model, reference, hold_compensation: ctc(hold_compensation),
    "ctc-paper": lambda model, reference, hold_compensation: ctc_paper(),
    "pd-gravity": lambda model, reference, hold_compensation: pd_gravity(),
    "slotine-li": lambda model, reference, hold_compensation: slotine_li_control(),
}


def loop_controller(name: str, model: Model, reference, hold_compensation: bool = True) -> Controller:
    """The controller called ``name`` as the closed loop builds it."""
    if name not in _LOOP_FACTORIES:
        raise ValueError(f"controller = {name!r}; expected one of {CONTROLLERS}")
    return _LOOP_FACTORIES[name](model, reference, hold_compensation)
