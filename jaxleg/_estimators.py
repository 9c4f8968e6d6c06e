"""Online estimators of theta in tau = Y theta, as (init, update) pairs of pure functions (optax's shape).

Every estimator takes the same ``update(state, measurement) -> state`` with one
``Measurement`` of a control step, and reads the fields it needs: the
regression pair (Y (m, n), tau (m,), m = 4 joint torques, n parameters) for
least squares and the gradient law, Slotine and Li's regressor and sliding
variable for their adaptation law, both for the composite one. Each has its
own state type. Hyperparameters live in the factory's closure and may be
traced (so they can be differentiated).

Precision: every matrix product here is asked for at ``Precision.HIGHEST``, so
on GPUs whose default float32 matmul is TF32-like the estimator still runs in
full float32, whatever ``jax_default_matmul_precision`` says.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from jaxleg import _linalg, _physical, _scalar, _square_root
from jaxleg._dims import BODY_PARAMS, LEG

RLS_ESTIMATORS = ("rls", "rls-sqrt")  # least squares on regression pairs (y, tau)
PAIR_ESTIMATORS = RLS_ESTIMATORS + ("rls-physical", "gradient")  # every estimator of regression pairs alone
TRACKING_ESTIMATORS = ("slotine-li", "composite")  # adaptation laws driven by Slotine-Li's sliding variable
ESTIMATORS = PAIR_ESTIMATORS + TRACKING_ESTIMATORS
MAX_LOG_STEP = 1.0  # "rls-physical": the largest change of a log-Cholesky coordinate in one update (an e-fold)
# Initial covariance (or gain) scale each estimator works with on the default leg: RLS's is a vague prior in
# theta's units, "rls-physical"'s is in log-Cholesky units, the gradient laws' a gain.
DEFAULT_P0 = {"rls": 1e6, "rls-sqrt": 1e6, "rls-physical": 1.0, "gradient": 1.0, "slotine-li": 0.5,
              "composite": 1e6}


class Measurement(NamedTuple):
    """What one control step gives an estimator; the fields it does not read may be None."""

    regressor: jax.Array | None = None  # (m, n) Y of the regression pair tau = Y theta
    torque: jax.Array | None = None  # (m,) N m, the pair's (measured or filtered) torque
    tracking_regressor: jax.Array | None = None  # (m, n) Slotine-Li's Y(q, qd, qd_r, qdd_r)
    sliding: jax.Array | None = None  # (m,) rad/s, Slotine-Li's sliding variable s
    dt: jax.Array | float | None = None  # () s, the control period the adaptation law steps over


class RLSState(NamedTuple):
    """State of "rls", the covariance form."""

    theta_hat: jax.Array  # (n,) current estimate
    cov: jax.Array  # (n, n) P
    count: jax.Array  # () int32, updates so far


class SqrtRLSState(NamedTuple):
    """State of "rls-sqrt" and "composite"."""

    theta_hat: jax.Array  # (n,)
    sqrt_cov: jax.Array  # (n, n) a square root S of the covariance, P = S S^T (upper triangular on a GPU)
    count: jax.Array  # () int32


class PhysicalRLSState(NamedTuple):
    """State of "rls-physical"."""

    theta_hat: jax.Array  # (n,) from_log_cholesky(coords), with entries past the 20 as they are
    sqrt_cov: jax.Array  # (n, n) an upper triangular square root of the coordinates' covariance
    count: jax.Array  # () int32
    coords: jax.Array  # (n,) the log-Cholesky coordinates the estimate comes from


class GainState(NamedTuple):
    """State of the gradient laws "gradient" and "slotine-li": a constant gain, no covariance."""

    theta_hat: jax.Array  # (n,)
    gain: jax.Array  # (n, n) Gamma
    count: jax.Array  # () int32


class Estimator(NamedTuple):
    """An online estimator.

    ``init(theta0, shape=None) -> state`` starts from P0 = p0 shape shape^T
    (shape (n, n), default the identity; a projector onto the identifiable
    combinations keeps P from winding up in directions no data can reach),
    ``update(state, measurement) -> state`` takes one ``Measurement`` and
    ``covariance(state) -> P`` (n, n) (the gain, for the gradient laws) and, where it is
    cheaper than from P, ``trace(state) -> trace P`` ().
    """

    init: Callable
    update: Callable
    covariance: Callable
    trace: Callable | None = None

    def covariance_trace(self, state) -> jax.Array:
        """trace P, (): ``trace`` where given, else the trace of ``covariance``."""
        return jnp.trace(self.covariance(state)) if self.trace is None else self.trace(state)


def _fields(name: str, measurement: Measurement, *fields: str) -> tuple:
    """The measurement's fields an estimator reads; ValueError naming the first one missing."""
    values = tuple(getattr(measurement, f) for f in fields)
    for field, value in zip(fields, values):
        if value is None:
            raise ValueError(f"Measurement.{field} = None; expected an array for the estimator {name!r} "
                             f"(it reads {', '.join(fields)})")
    return values


def _cap(p_trace, max_trace):
    """Factor (<= 1) that brings trace(P) down to max_trace: guards covariance wind-up under forgetting.

    A safeguard, not differentiated: with no cap (max_trace = inf) its derivative would
    be 0 * inf = NaN in every gradient through the estimator.
    """
    return jax.lax.stop_gradient(jnp.minimum(1.0, max_trace / jnp.maximum(p_trace, jnp.finfo(p_trace.dtype).tiny)))


def _init(p0, state_type, square_root: bool = False):
    """``init(theta0, shape=None)`` starting the matrix state at p0 shape shape^T (default p0 I), or with
    square_root its upper triangular root sqrt(p0) U, U U^T = shape shape^T."""
    def init(theta0, shape=None):
        p0_ = jnp.asarray(p0, theta0.dtype)
        if shape is None:
            matrix = (jnp.sqrt(p0_) if square_root else p0_) * jnp.eye(theta0.shape[0], dtype=theta0.dtype)
        else:
            root = _square_root.upper_root
            matrix = jnp.sqrt(p0_) * root(shape) if square_root else p0_ * _linalg.matmul(shape, shape.T)
        return state_type(theta0, matrix, jnp.zeros((), jnp.int32))
    return init


def _sqrt_update(state: SqrtRLSState, y, tau, forgetting, noise, max_trace, form: str = "") -> SqrtRLSState:
    """The square-root update with the pair (y (m, n), tau (m,)), one torque after another.

    ``form`` "columns": Carlson's, on the upper triangular root as its columns, so a compiled kernel carries
    n (n + 1) / 2 values, not n^2 (only the upper entries are read; the new root's lower ones are zeros).
    "whole": Potter's on the whole root, a rank-one correction a torque, the root written once
    (``potter_sequence``; n steps on growing columns, each a kernel of its own on a CPU, were the largest cost
    of a robot's loop there).
    "" (default): "whole" on a CPU, "columns" elsewhere. Both give the same P to rounding.
    """
    unforget = jax.lax.rsqrt(jnp.asarray(forgetting, y.dtype))
    r = jnp.asarray(noise, y.dtype)
    inverse_sqrt_r = jax.lax.rsqrt(r)

    def by_columns(root, theta, y, tau):
        n = y.shape[1]
        columns = [root[:j + 1, j] * unforget for j in range(n)]  # S's column j, rows 0..j
        for y_i, tau_i in zip(y, tau):
            columns, gain, inverse_root = _square_root.carlson_columns(columns, y_i, r, inverse_sqrt_r)
            theta = theta + gain * ((tau_i - jnp.sum(y_i * theta)) * inverse_root**2)
        cap = jnp.sqrt(_cap(sum(jnp.sum(column**2) for column in columns), max_trace))
        return jnp.stack([jnp.concatenate([column * cap, jnp.zeros((n - 1 - j,), y.dtype)])
                          for j, column in enumerate(columns)], axis=1), theta

    def whole(root, theta, y, tau):
        root, gains, inverse_roots = _square_root.potter_sequence(root * unforget, y, r)
        for y_i, tau_i, gain, inverse_root in zip(y, tau, gains, inverse_roots):
            theta = theta + gain * ((tau_i - jnp.sum(y_i * theta)) * inverse_root**2)
        return root * jnp.sqrt(_cap(jnp.sum(root**2), max_trace)), theta

    args = (state.sqrt_cov, state.theta_hat, y, tau)  # the kernels (the default) read its upper entries only
    if form:
        s, theta = {"columns": by_columns, "whole": whole}[form](*args)
    else:
        s, theta = _scalar.cpu_or_default(whole, by_columns, *args)
    return SqrtRLSState(theta, s, state.count + 1)


def _sqrt_covariance(state) -> jax.Array:
    return _linalg.matmul(state.sqrt_cov, state.sqrt_cov.T)


def _sqrt_trace(state) -> jax.Array:
    """trace S S^T: the sum of S's squares, without the product."""
    return jnp.sum(state.sqrt_cov**2)


def rls(forgetting=1.0, noise=1.0, p0=1.0, max_trace=jnp.inf) -> Estimator:
    """The paper's multi-output recursive least squares, covariance form.

    .. math::
        S = \\lambda r I + Y P Y^T,\\quad K = P Y^T S^{-1},\\quad
        \\hat\\theta \\mathrel{+}= K (\\tau - Y \\hat\\theta),\\quad P = (P - K Y P) / \\lambda

    With lambda = forgetting = 1 and r = noise = 1 this is the paper's
    K = P Phi^T (I + Phi P Phi^T)^-1. P starts at p0 I and is symmetrised after
    each update. In float32 the subtraction P - K Y P loses definiteness after
    many well-excited updates (a leg whose r I + Phi P Phi^T is then no longer
    positive definite turns NaN and is flagged diverged); use ``rls_sqrt`` there.

    Args:
      forgetting: lambda in (0, 1]; the data's memory is about 1 / (1 - lambda) updates.
      noise: r > 0, the measurement-noise weight (variance of one torque, N^2 m^2, relative to p0).
      p0: initial covariance scale.
      max_trace: trace(P) is scaled down to at most this (inf: never).
    """
    init = _init(p0, RLSState)

    def update(state, measurement):
        y, tau = _fields("rls", measurement, "regressor", "torque")
        m = y.shape[0]
        p = state.cov
        pyt = _linalg.matmul(p, y.T)
        s = forgetting * noise * jnp.eye(m, dtype=y.dtype) + _linalg.matmul(y, pyt)
        gain = _linalg.cholesky_solve(s, pyt.T)[0].T  # s >= r I: positive definite while P is
        theta = state.theta_hat + _linalg.matmul(gain, tau - _linalg.matmul(y, state.theta_hat))
        p = (p - _linalg.matmul(gain, pyt.T)) / forgetting
        p = 0.5 * (p + p.T)
        p = p * _cap(jnp.trace(p), max_trace)
        return RLSState(theta, p, state.count + 1)

    return Estimator(init, update, lambda state: state.cov)


def rls_sqrt(forgetting=1.0, noise=1.0, p0=1.0, max_trace=jnp.inf) -> Estimator:
    """Square-root RLS: numerically robust in float32.

    Keeps a square root S with P = S S^T and takes the m torques of one update one
    after another, which equals the multi-output update because their noise is
    independent (r I). On a GPU (and in the Pallas kernels) S is upper triangular,
    Carlson's form: per torque i, with regressor row y_i, f = S^T y_i and
    alpha_0 = r, column j of S (j = 1..n) becomes

    .. math::
        \\alpha_j = \\alpha_{j-1} + f_j^2,\\quad
        S_{:j} \\leftarrow \\sqrt{\\alpha_{j-1}/\\alpha_j}\\,
        \\bigl(S_{:j} - f_j k_{j-1} / \\alpha_{j-1}\\bigr),\\quad
        k_j = k_{j-1} + f_j S_{:j}

    (k_0 = 0, S_{:j} the old column), and the gain is K = k_n / alpha_n = P y_i / (y_i^T P y_i + r).
    On a CPU S is Potter's full root, S <- S - K f^T / (1 + sqrt(r / alpha_n)): n^2 entries instead of
    n (n + 1) / 2, but a rank-one update instead of n steps, what XLA compiles well there (``_sqrt_update``).
    S is divided by sqrt(lambda) first for the forgetting. Why a root:
    P = S S^T is symmetric positive semi-definite by construction, whatever the
    rounding, and S carries half of P's dynamic range (cond(S) = sqrt(cond(P))),
    while the covariance form's P - K Y P subtraction can lose definiteness in
    float32. The update is all products, sums and square roots (no LAPACK call),
    and its products are asked for at full precision (not a GPU's TF32). Same arguments as ``rls``;
    ``init`` brings a given shape to a triangular root once, by a QR factorisation.
    """
    def update(state, measurement):
        y, tau = _fields("rls-sqrt", measurement, "regressor", "torque")
        return _sqrt_update(state, y, tau, forgetting, noise, max_trace)

    return Estimator(_init(p0, SqrtRLSState, square_root=True), update, _sqrt_covariance, _sqrt_trace)


def _floor_log_diagonal(phi: jax.Array, inertial: int = LEG.inertial) -> jax.Array:
    """phi (inertial + k,) with each body's log-diagonal kept at most -0.25 log(eps) below its largest.

    A direction the torques barely see lets noise walk its log-diagonal towards -inf
    (exp's gradient vanishes there, so nothing pulls it back); below eps of the
    largest, J = U U^T is singular to rounding and the body no longer tests physical.
    The floor keeps U's diagonal within eps^(1/4) of its largest (1.2e-4 in float64,
    1.9e-2 in float32), so J's diagonal pivots stay within sqrt(eps), far above rounding.
    """
    floor = 0.25 * jnp.log(jnp.finfo(phi.dtype).eps)
    parts = []
    for start in range(0, inertial, BODY_PARAMS):
        diagonal = phi[start:start + 4]  # the log-Cholesky diagonal of the body
        parts += [jnp.maximum(diagonal, jnp.max(diagonal) + floor), phi[start + 4:start + BODY_PARAMS]]
    return jnp.concatenate(parts + [phi[inertial:]])


def rls_physical(forgetting=1.0, noise=1.0, p0=1.0, max_trace=jnp.inf, inertial: int = LEG.inertial) -> Estimator:
    """RLS in log-Cholesky coordinates (an extended Kalman filter): every estimate is a physical leg (or robot).

    theta, the inertial parameters (``params="inertial"``: the leg's 20, a robot's
    ``inertial`` = 10 nbody), is estimated as
    theta = from_log_cholesky(phi), each body's pseudo-inertia J = U U^T with U
    upper triangular and exp'd diagonal, so every phi is a rigid body with
    positive density. The torque Y theta(phi) is linearised at the current
    phi, H = Y d theta / d phi, and the square-root RLS step (``rls_sqrt``)
    is taken on phi with the regression pair (H, tau - Y theta(phi) + H phi).
    A step is cut to at most MAX_LOG_STEP in every coordinate (a trust region:
    the linearisation holds only nearby, and exp must not overflow when the
    noise weight understates the noise), and each link's log-diagonal is kept
    within -0.25 log(eps) of its largest, so J stays definite to rounding. The
    linearisation's early errors stay in P, so on exact data it approaches the
    truth slowly rather than exactly; forgetting < 1 lets them go.
    P is phi's covariance: p0 is in log-Cholesky units (about 1: a change of
    one e-fold in a principal direction), not in theta's. Entries of theta past
    the inertial ones (friction columns) are linear coordinates of their own. ``init`` ignores
    ``shape``, since directions the torques cannot see are harmless here:
    they stay physical whatever they do.
    """
    n = inertial  # entries past the inertial parameters (friction columns) are estimated as they are

    def to_theta(phi):
        return jnp.concatenate([_physical.from_log_cholesky(phi[:n]), phi[n:]])

    def init(theta0, shape=None):
        del shape
        phi = jnp.concatenate([_physical.to_log_cholesky(theta0[:n]), theta0[n:]])
        root = _init(p0, SqrtRLSState, square_root=True)(phi).sqrt_cov
        return PhysicalRLSState(theta0, root, jnp.zeros((), jnp.int32), phi)

    def update(state, measurement):
        y, tau = _fields("rls-physical", measurement, "regressor", "torque")
        phi = state.coords
        theta = to_theta(phi)
        h = jnp.concatenate([_physical.log_cholesky_regressor(y[:, :n], phi[:n]), y[:, n:]],  # Y dtheta/dphi
                            axis=1)
        linear = _sqrt_update(SqrtRLSState(phi, state.sqrt_cov, state.count), h,
                              tau - _linalg.matmul(y, theta) + _linalg.matmul(h, phi), forgetting, noise, max_trace)
        step = linear.theta_hat - phi
        phi = phi + step * jnp.minimum(1.0, MAX_LOG_STEP / jnp.maximum(jnp.max(jnp.abs(step[:n])), 1e-30))
        phi = _floor_log_diagonal(phi, n)
        return PhysicalRLSState(to_theta(phi), linear.sqrt_cov, linear.count, phi)

    return Estimator(init, update, _sqrt_covariance, _sqrt_trace)


def gradient(p0=1.0, noise=1.0, **_) -> Estimator:
    """The normalised gradient estimator on regression pairs, with a constant gain Gamma = p0 shape shape^T.

    .. math::
        \\hat\\theta \\mathrel{+}= \\frac{\\Gamma Y^T (\\tau - Y\\hat\\theta)}{r + \\operatorname{tr}(Y \\Gamma Y^T)}

    The normalisation keeps each step inside the prediction error (stable for
    any Gamma and any size of Y); without a covariance to shrink, it keeps
    following the data as RLS with forgetting does, but converges more slowly
    along weakly excited directions. r = noise (N^2 m^2); forgetting and the
    trace cap do not apply.
    """
    def update(state, measurement):
        y, tau = _fields("gradient", measurement, "regressor", "torque")
        gy = _linalg.matmul(state.gain, y.T)
        step = _linalg.matmul(gy, tau - _linalg.matmul(y, state.theta_hat)) / (noise + jnp.sum(y * gy.T))
        return GainState(state.theta_hat + step, state.gain, state.count + 1)

    return Estimator(_init(p0, GainState), update, lambda state: state.gain)


def slotine_li(p0=1.0, **_) -> Estimator:
    """Slotine and Li's adaptation law, theta_hat_dot = -Gamma Y^T s, one explicit Euler step per update.

    ``update(state, measurement)`` reads the controller's regressor Y(q, qd, qd_r, qdd_r)
    (m, n), the sliding variable s (m,) and the control period dt, and steps
    theta_hat by -Gamma Y^T s dt. Gamma stays at its initial value p0 shape shape^T:
    a gradient law, no covariance update. The other RLS settings do not apply.
    """
    def update(state, measurement):
        y, s, dt = _fields("slotine-li", measurement, "tracking_regressor", "sliding", "dt")
        step = _linalg.matmul(state.gain, _linalg.matmul(y.T, dt * s))
        return GainState(state.theta_hat - step, state.gain, state.count + 1)

    return Estimator(_init(p0, GainState), update, lambda state: state.gain)


def composite(forgetting=1.0, noise=1.0, p0=1.0, max_trace=jnp.inf) -> Estimator:
    """Slotine and Li's composite adaptation: tracking error and prediction error drive one estimate.

    .. math::
        \\hat\\theta \\mathrel{+}= \\underbrace{P W^T (\\tau - W \\hat\\theta)}_{\\text{RLS}}
        - P Y^T s \\, dt

    with P the square-root RLS covariance of the prediction term (forgetting,
    trace cap and noise weight as ``rls_sqrt``: bounded-gain forgetting keeps P,
    and with it the tracking term's gain, from vanishing). ``update(state, measurement)``
    reads both: the regression pair (W, tau) and Slotine-Li's regressor
    Y(q, qd, qd_r, qdd_r), sliding variable s and control period dt.
    """
    def update(state, measurement):
        w, tau, y, s, dt = _fields("composite", measurement, "regressor", "torque", "tracking_regressor", "sliding",
                                   "dt")
        state = _sqrt_update(state, w, tau, forgetting, noise, max_trace)
        root = state.sqrt_cov
        step = _linalg.matmul(root, _linalg.matmul(root.T, _linalg.matmul(y.T, dt * s)))
        return state._replace(theta_hat=state.theta_hat - step)

    return Estimator(_init(p0, SqrtRLSState, square_root=True), update, _sqrt_covariance, _sqrt_trace)


def make_estimator(name: str, **settings) -> Estimator:
    """The estimator called ``name`` (one of ESTIMATORS) with the given hyperparameters."""
    factories = {"rls": rls, "rls-sqrt": rls_sqrt, "rls-physical": rls_physical, "gradient": gradient,
                 "slotine-li": slotine_li, "composite": composite}
    if name in factories:
        return factories[name](**settings)
    raise ValueError(f"estimator = {name!r}; expected one of {ESTIMATORS}")
