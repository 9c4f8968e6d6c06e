"""Square roots of a covariance, P = S S^T: the upper triangular one built from any factor and updated by one
scalar measurement without forming P (Carlson 1973), and Potter's updates of a root of any shape (1963)."""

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


def potter_sequence(root, y, r):
    """Potter's updates of S (n, n) by the scalar measurements y (m, n) in turn, the root written once.

    The i-th is Potter's (1963): S_i = S_{i-1} - gamma_i k_i f_i^T with f_i = S_{i-1}^T y_i,
    alpha_i = r + f_i.f_i, k_i = S_{i-1} f_i = P_{i-1} y_i and gamma_i = 1 / (alpha_i + sqrt(r alpha_i)), so
    S_i S_i^T = P_{i-1} - P_{i-1} y_i y_i^T P_{i-1} / alpha_i (S does not stay triangular). With
    S_{i-1} = S - sum_{j<i} gamma_j k_j f_j^T both vectors follow from products with S itself and corrections
    in n dimensions: f_i = S^T y_i - sum_j gamma_j (k_j . y_i) f_j, k_i = S f_i - sum_j gamma_j (f_j . f_i) k_j.
    The root is read 2 m times and written once instead of m times. Returns (the new root, the gains
    P_{i-1} y_i (m, n), 1 / sqrt(alpha_i) (m,)).
    """
    fs, ks, gammas, inverses = [], [], [], []
    for y_i in y:
        f = _linalg.matmul(y_i, root)
        for f_j, k_j, gamma_j in zip(fs, ks, gammas):
            f = f - (gamma_j * jnp.sum(k_j * y_i)) * f_j
        alpha = r + jnp.sum(f * f)
        k = _linalg.matmul(root, f)
        for f_j, k_j, gamma_j in zip(fs, ks, gammas):
            k = k - (gamma_j * jnp.sum(f_j * f)) * k_j
        inverse = jax.lax.rsqrt(alpha)
        fs.append(f)
        ks.append(k)
        inverses.append(inverse)
        gammas.append(inverse / (jnp.sqrt(alpha) + jnp.sqrt(r)))
    correction = sum((gamma * k)[:, None] * f for f, k, gamma in zip(fs, ks, gammas))
    return root - correction, jnp.stack(ks), jnp.stack(inverses)
