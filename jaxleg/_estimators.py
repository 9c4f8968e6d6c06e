"""Online estimators of theta in tau = Y theta, as (init, update) pairs of pure functions.

``update(state, y, tau)`` takes one multi-output measurement: y (m, n) and
tau (m,), m = 4 joint torques, n parameters. Hyperparameters live in the
factory's closure and may be traced (so they can be differentiated).

Precision: every matrix product here is asked for at ``Precision.HIGHEST``, so
on GPUs whose default float32 matmul is TF32-like the estimator still runs in
full float32, whatever ``jax_default_matmul_precision`` says.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

ESTIMATORS = ("rls", "rls-sqrt")
_HI = jax.lax.Precision.HIGHEST


def _mm(a, b):
    return jnp.matmul(a, b, precision=_HI)


class RLSState(NamedTuple):
    """State of either RLS form."""

    theta_hat: jax.Array  # (n,) current estimate
    cov: jax.Array  # (n, n): P for "rls"; its lower-triangular square root S (P = S S^T) for "rls-sqrt"
    count: jax.Array  # () int32, updates so far


class Estimator(NamedTuple):
    """An online estimator.

    ``init(theta0, shape=None) -> state`` starts from P0 = p0 shape shape^T
    (shape (n, n), default the identity; a projector onto the identifiable
    combinations keeps P from winding up in directions no data can reach),
    ``update(state, y, tau) -> state`` takes one measurement and
    ``covariance(state) -> P`` (n, n).
    """

    init: Callable[..., RLSState]
    update: Callable[[RLSState, jax.Array, jax.Array], RLSState]
    covariance: Callable[[RLSState], jax.Array]


def _cap(p_trace, max_trace):
    """Factor (<= 1) that brings trace(P) down to max_trace: guards covariance wind-up under forgetting."""
    return jnp.minimum(1.0, max_trace / jnp.maximum(p_trace, jnp.finfo(p_trace.dtype).tiny))


def rls(forgetting=1.0, noise=1.0, p0=1.0, max_trace=jnp.inf) -> Estimator:
    """The paper's multi-output recursive least squares, covariance form.

    .. math::
        S = \\lambda r I + Y P Y^T,\\quad K = P Y^T S^{-1},\\quad
        \\hat\\theta \\mathrel{+}= K (\\tau - Y \\hat\\theta),\\quad P = (P - K Y P) / \\lambda

    With lambda = forgetting = 1 and r = noise = 1 this is the paper's
    K = P Phi^T (I + Phi P Phi^T)^-1. P starts at p0 I and is symmetrised after
    each update. In float32 the subtraction P - K Y P loses definiteness after
    many well-excited updates; use ``rls_sqrt`` there.

    Args:
      forgetting: lambda in (0, 1]; the data's memory is about 1 / (1 - lambda) updates.
      noise: r > 0, the measurement-noise weight (variance of one torque, N^2 m^2, relative to p0).
      p0: initial covariance scale.
      max_trace: trace(P) is scaled down to at most this (inf: never).
    """
    def init(theta0, shape=None):
        shape = jnp.eye(theta0.shape[0], dtype=theta0.dtype) if shape is None else shape
        return RLSState(theta0, p0 * _mm(shape, shape.T), jnp.zeros((), jnp.int32))

    def update(state, y, tau):
        m = y.shape[0]
        p = state.cov
        pyt = _mm(p, y.T)
        s = forgetting * noise * jnp.eye(m, dtype=y.dtype) + _mm(y, pyt)
        gain = jnp.linalg.solve(s, pyt.T).T
        theta = state.theta_hat + _mm(gain, tau - _mm(y, state.theta_hat))
        p = (p - _mm(gain, pyt.T)) / forgetting
        p = 0.5 * (p + p.T)
        p = p * _cap(jnp.trace(p), max_trace)
        return RLSState(theta, p, state.count + 1)

    return Estimator(init, update, lambda state: state.cov)


def rls_sqrt(forgetting=1.0, noise=1.0, p0=1.0, max_trace=jnp.inf) -> Estimator:
    """Square-root RLS by QR (the array algorithm): numerically robust in float32.

    Keeps S with P = S S^T. One update triangularises the pre-array

    .. math::
        A = \\begin{bmatrix} \\sqrt{r} I & Y S / \\sqrt\\lambda \\\\ 0 & S / \\sqrt\\lambda \\end{bmatrix}
        = L Q^T,\\quad L = \\begin{bmatrix} L_{11} & 0 \\\\ L_{21} & S' \\end{bmatrix}

    by a QR factorisation of A^T. Then L11 L11^T is the innovation covariance,
    K = L21 L11^-1 and S' is the new square root. Why this form: P = S' S'^T is
    symmetric positive semi-definite by construction, whatever the rounding, and
    the QR is backward stable, so the factor carries half the dynamic range of P
    (cond(S) = sqrt(cond(P))); the covariance form's P - K Y P subtraction (and
    Joseph's form, which is symmetric but still not definite under rounding)
    can lose definiteness in float32. Same arguments as ``rls``.
    """
    def init(theta0, shape=None):
        shape = jnp.eye(theta0.shape[0], dtype=theta0.dtype) if shape is None else shape
        return RLSState(theta0, jnp.sqrt(jnp.asarray(p0, theta0.dtype)) * shape, jnp.zeros((), jnp.int32))

    def update(state, y, tau):
        m, n = y.shape
        dtype = y.dtype
        s = state.cov / jnp.sqrt(forgetting)
        top = jnp.concatenate([jnp.sqrt(noise) * jnp.eye(m, dtype=dtype), _mm(y, s)], axis=1)
        bottom = jnp.concatenate([jnp.zeros((n, m), dtype), s], axis=1)
        r = jnp.linalg.qr(jnp.concatenate([top, bottom], axis=0).T, mode="r")
        low = r.T  # A Q = L, lower triangular
        l11, l21, s_new = low[:m, :m], low[m:, :m], low[m:, m:]
        innovation = tau - _mm(y, state.theta_hat)
        theta = state.theta_hat + _mm(l21, jax.scipy.linalg.solve_triangular(l11, innovation, lower=True))
        s_new = s_new * jnp.sqrt(_cap(jnp.sum(s_new**2), max_trace))
        return RLSState(theta, s_new, state.count + 1)

    return Estimator(init, update, lambda state: _mm(state.cov, state.cov.T))


def make_estimator(name: str, **settings) -> Estimator:
    """The estimator called ``name`` (one of ESTIMATORS) with the given hyperparameters."""
    if name == "rls":
        return rls(**settings)
    if name == "rls-sqrt":
        return rls_sqrt(**settings)
    raise ValueError(f"estimator = {name!r}; expected one of {ESTIMATORS}")
