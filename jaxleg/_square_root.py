"""Square roots of a covariance, P = S S^T: the upper triangular one built from any factor and updated by one
scalar measurement without forming P (Carlson 1973), and Potter's update of a root of any shape (1963)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxleg import _linalg


def upper_root(shape: jax.Array) -> jax.Array:
    """Upper triangular U (n, n) with U U^T = shape shape^T, shape (n, n) of any rank.

    From the QR factorisation of the flipped transpose, shape^T J = Q R (J reverses the order):
    shape shape^T = J R^T R J, so U = J R^T J (Householder's QR needs no definiteness).
    """
    r = jnp.linalg.qr(shape.T[:, ::-1], mode="r")
    return r.T[::-1, ::-1]


def carlson_columns(columns, y_i, r, inverse_sqrt_r):
    """One scalar measurement's update of an upper triangular root S, P = S S^T, given as its columns.

    Returns (the new columns, P y_i, 1 / sqrt(y_i^T P y_i + r)). Column j takes f_j = (S^T y_i)_j,
    alpha_j = r + f_1^2 + ... + f_j^2 and the partial gain k_j = S_:j f_:j of the columns before it:
    S_:j <- sqrt(alpha_{j-1} / alpha_j) (S_:j - f_j k_{j-1} / alpha_{j-1}) (Carlson 1973), so
    S S^T becomes P - P y_i y_i^T P / alpha_n. Both factors are alpha_{j-1} g and f_j g with
    g = 1 / sqrt(alpha_{j-1} alpha_j): one reciprocal square root a column, no division.
    """
    alpha, inverse, k, new = r, inverse_sqrt_r, None, []
    for j, column in enumerate(columns):
        f = jnp.sum(column * y_i[:j + 1])
        alpha_next = alpha + f**2
        inverse_next = jax.lax.rsqrt(alpha_next)
        g = inverse * inverse_next
        if k is None:  # k_0 = 0
            new.append((alpha * g) * column)
            k = f * column
        else:
            k = jnp.concatenate([k, jnp.zeros((1,), y_i.dtype)])
            new.append((alpha * g) * column - (f * g) * k)
            k = k + f * column
        alpha, inverse = alpha_next, inverse_next
    return new, k, inverse


def potter(root, y_i, r):
    """One scalar measurement's update of a square root S (n, n) of any shape, P = S S^T (Potter 1963):
    f = S^T y_i, alpha = r + f.f, S <- S - (S f) f^T / (alpha + sqrt(r alpha)), so S S^T becomes
    P - P y_i y_i^T P / alpha. No recursion over the columns: two reductions and a rank-one update of the whole
    root (S does not stay triangular), what XLA compiles well on a CPU. Returns (the new root, P y_i,
    1 / sqrt(alpha))."""
    f = _linalg.matmul(y_i, root)  # S^T y_i
    alpha = r + jnp.sum(f * f)
    k = _linalg.matmul(root, f)  # S f = P y_i
    inverse = jax.lax.rsqrt(alpha)
    gamma = inverse / (jnp.sqrt(alpha) + jnp.sqrt(r))  # 1 / (alpha + sqrt(r alpha))
    return root - (gamma * k)[:, None] * f, k, inverse

