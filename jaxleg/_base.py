"""The base parameters of any robot: the combinations of its inertial parameters that joint torques identify.

Computed numerically, from the regressor stacked over random states within the joint ranges: its rank (singular
values above a tolerance) and two descriptions of one subspace, an orthonormal basis and the regrouped base
parameters of Gautier and Khalil (each named after the parameter it keeps, the others folded in).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxleg._dims import INERTIAL_FIELDS
from jaxleg._robot import Robot
from jaxleg._tree import inertial_regressor, random_states


class BaseParameters(NamedTuple):
    """The combinations of a robot's inertial parameters that joint torques identify (``base_parameters``).

    Two descriptions of one subspace: an orthonormal basis, and the regrouped base parameters of Gautier and
    Khalil, theta_b = pi[independent] + regrouping @ pi[dependent], each named after its independent parameter,
    the rest folded into it. Torques are Y[:, independent] @ theta_b for every state and every pi.
    """

    rank: int  # how many: the stacked regressor's numerical rank
    basis: jax.Array  # (10 nbody, rank) orthonormal: the identifiable combinations are basis.T @ pi.ravel()
    singular_values: jax.Array  # (10 nbody,) of the stacked regressor, largest first
    tol: float  # a singular value counts where it is at least tol times the largest
    independent: tuple  # (rank,) indices into pi.ravel(): the regressor columns kept, ascending
    dependent: tuple  # (10 nbody - rank,) the others, each a combination of the independent columns
    regrouping: np.ndarray  # (rank, 10 nbody - rank) float64: Y[:, dependent] = Y[:, independent] @ regrouping

    def combine(self, pi):
        """theta_b (..., rank), in kg, kg m or kg m^2 as its named parameter, of pi (..., nbody, 10)."""
        flat = pi.reshape(*pi.shape[:-2], -1)
        own = flat[..., np.asarray(self.independent, int)]
        if not self.dependent:
            return own
        folded = jnp.asarray(self.regrouping, flat.dtype)
        return own + jnp.einsum("ij,...j->...i", folded, flat[..., np.asarray(self.dependent, int)],
                                precision=jax.lax.Precision.HIGHEST)

    def names(self, robot: Robot, *, digits: int = 3) -> tuple:
        """Each base parameter as "body.field + k body.field ...", the coefficients to ``digits`` figures;
        terms below tol times the largest coefficient (1e-9 in float64) are left out as rounding."""
        label = lambda i: f"{robot.body_names[i // 10]}.{INERTIAL_FIELDS[i % 10]}"
        scale = max(1.0, float(np.max(np.abs(self.regrouping), initial=0.0)))
        out = []
        for row, i in enumerate(self.independent):
            terms = [label(i)]
            for col, j in enumerate(self.dependent):
                k = float(self.regrouping[row, col])
                if abs(k) > self.tol * scale:
                    terms.append(f"{'-' if k < 0 else '+'} {abs(k):.{digits}g} {label(j)}")
            out.append(" ".join(terms))
        return tuple(out)


def base_parameters(robot: Robot, key, states: int = 50, tol: float = 1e-9, dtype=None) -> BaseParameters:
    """The rank and an orthonormal basis of the identifiable combinations of robot's parameters: the stacked
    regressor (states x nv, 10 nbody) over ``random_states``, its singular values at least tol x the largest.

    tol 1e-9 suits float64 (the unidentifiable directions' values are rounding, 1e-15 of the largest); in
    float32 a tol near 1e-4 does. A combination that no state excites is not identifiable by any measurement.
    """
    q, qd, qdd = random_states(robot, key, states, dtype)
    stacked = jax.vmap(lambda *x: inertial_regressor(robot, *x))(q, qd, qdd).reshape(-1, robot.nbody * 10)
    _, s, vt = jnp.linalg.svd(stacked, full_matrices=False)
    rank = int(jnp.sum(s >= tol * s[0]))
    independent, dependent, regrouping = regroup(np.asarray(stacked, np.float64), rank, tol)
    return BaseParameters(rank, vt[:rank].T, s, tol, independent, dependent, regrouping)


@functools.lru_cache(maxsize=32)
def loop_base(robot: Robot, dtype) -> BaseParameters:
    """The robot's base parameters as the loop's model takes them: computed once (at trace time too) in dtype,
    tol 1e-9 in float64 and 1e-5 in float32."""
    with jax.ensure_compile_time_eval():
        tol = 1e-9 if jnp.dtype(dtype) == jnp.float64 else 1e-5
        return base_parameters(robot, jax.random.key(0), _enough(robot, 50), tol, dtype)


def _enough(robot: Robot, n: int) -> int:
    """At least n states, and enough that the stacked regressor has twice as many rows as columns."""
    return max(n, -(-20 * robot.nbody // robot.nv))


@functools.lru_cache(maxsize=32)
def fit_states(robot: Robot, n: int, seed: int) -> tuple:
    """At least n fixed states (q, qd, qdd) of ``random_states`` (twice as many torques as inertial parameters),
    host arrays (states, nv): constants, not a PRNG in a program."""
    with jax.ensure_compile_time_eval():
        return tuple(np.asarray(x) for x in random_states(robot, jax.random.key(seed), _enough(robot, n)))


def regroup(stacked: np.ndarray, rank: int, tol: float = 1e-9) -> tuple:
    """(independent, dependent, regrouping) of a stacked regressor (rows, n) of numerical rank ``rank``: a column
    is independent when it is not a combination of the columns before it (pi's order: bodies from the root, m
    first, so a child's parameters fold into its parent's, as in Gautier and Khalil's regrouping), and the
    regrouping holds the least-squares coefficients (rank, n - rank) with which the independent columns make the
    others. Host float64; where the triangular factor's diagonal does not find ``rank`` columns (a badly scaled
    regressor), QR with column pivoting chooses them."""
    import scipy.linalg
    diagonal = np.abs(np.diag(np.linalg.qr(stacked, mode="r")))
    chosen = np.flatnonzero(diagonal > tol * np.linalg.norm(stacked, 2))
    if chosen.size != rank:
        chosen = scipy.linalg.qr(stacked, mode="economic", pivoting=True)[2][:rank]
    independent = tuple(sorted(int(i) for i in chosen))
    dependent = tuple(i for i in range(stacked.shape[1]) if i not in independent)
    kept = stacked[:, list(independent)]
    regrouping = np.linalg.lstsq(kept, stacked[:, list(dependent)], rcond=None)[0] if dependent else np.zeros(
        (rank, 0))
    return independent, dependent, regrouping
