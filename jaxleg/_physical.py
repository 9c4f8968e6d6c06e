"""Physical consistency of inertial parameters, 10 a body (the leg's 20, or any tree's 10 nbody): pseudo-inertia,
projection and log-Cholesky.

A link's (10,) parameters pi (``_inertia`` order) are those of a rigid body
with a positive mass density exactly when its pseudo-inertia

.. math::
    J = \\begin{pmatrix} \\Sigma & h \\\\ h^T & m \\end{pmatrix},\\quad
    \\Sigma = \\tfrac12 \\operatorname{tr}(I_o)\\,1 - I_o = \\int r r^T \\, dm,\\quad h = m c

is positive definite (Wensing, Kim and Slotine, 2017): this holds the mass
positive, the inertia about the CoM positive definite and its triangle
inequalities strict. J is linear in pi, so the physical parameters form a
convex cone; ``project_physical`` maps any pi into it and
``from_log_cholesky`` parametrises it without constraints (Rucker and Wensing,
2022: J = U U^T with U upper triangular, its diagonal the exponentials of
four free numbers).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxleg import _inertia, _linalg
from jaxleg._dims import BODY_PARAMS, LEG
from jaxleg._params import LegParams, replace_unchecked
from jaxleg._robot import RobotParams
from jaxleg._types import Flag, Inertial, LinkInertial, PseudoInertia

N_LOG_CHOLESKY = LEG.inertial  # BODY_PARAMS per link: 4 log-diagonal and 6 off-diagonal entries of U
_UPPER = ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))
MIN_EIGENVALUE = 1e-5  # ``project_physical``'s floor, relative to J's largest eigenvalue


def _bodies(pi) -> int:
    """The bodies of parameters pi (..., 10 nbody): any tree's, the leg's two by default."""
    return pi.shape[-1] // BODY_PARAMS


def pseudo_inertia(pi_link: LinkInertial) -> PseudoInertia:
    """J (4, 4) of one link's (10,) parameters, in kg m^2 (Sigma), kg m (h) and kg (m)."""
    mass, first, i_origin = _inertia.unpack_link(pi_link)
    sigma = 0.5 * jnp.trace(i_origin) * jnp.eye(3, dtype=pi_link.dtype) - i_origin
    top = jnp.concatenate([sigma, first[:, None]], axis=1)
    return jnp.concatenate([top, jnp.concatenate([first, mass[None]])[None, :]], axis=0)


def link_from_pseudo_inertia(j: jax.Array) -> jax.Array:
    """The (10,) parameters of pseudo-inertia J (4, 4), the inverse of ``pseudo_inertia``."""
    sigma = j[:3, :3]
    i_origin = jnp.trace(sigma) * jnp.eye(3, dtype=j.dtype) - sigma
    second = jnp.stack([i_origin[i, k] for i, k in _inertia._TRIU])
    return jnp.concatenate([j[3, 3][None], j[:3, 3], second])


def _link_pivots(pi_link: jax.Array) -> list:
    """The 4 pivots of the LDL^T elimination of one link's J, without pivoting: all > 0 iff J is positive definite.

    Scalar arithmetic on J's entries (no scatter, no matrix op), so it compiles
    and fuses like the Newton-Euler code.
    """
    m, hx, hy, hz, ixx, ixy, iyy, ixz, iyz, izz = (pi_link[i] for i in range(10))
    half = 0.5 * (ixx + iyy + izz)
    j = [[half - ixx, -ixy, -ixz, hx], [-ixy, half - iyy, -iyz, hy], [-ixz, -iyz, half - izz, hz], [hx, hy, hz, m]]
    pivots = []
    for k in range(4):
        pivots.append(j[k][k])
        j = [[j[r][c] - j[r][k] * j[k][c] / j[k][k] for c in range(4)] for r in range(4)]
    return pivots


def is_physical(pi: Inertial) -> Flag:
    """Whether the parameters pi (..., 10 nbody) are physical: every body's pseudo-inertia positive definite, (...)
    bool (the leg's 20: both links').

    Closed form (four elimination pivots per link, no LAPACK call), so it fuses
    into a batched loop; a non-finite pi is not physical.
    """
    links = [jnp.moveaxis(pi[..., BODY_PARAMS * i:BODY_PARAMS * (i + 1)], -1, 0) for i in range(_bodies(pi))]
    pivots = jnp.stack(sum((_link_pivots(link) for link in links), []), axis=-1)
    return jnp.all(pivots > 0, axis=-1) & jnp.all(jnp.isfinite(pi), axis=-1)


def project_physical(pi: Inertial, min_eigenvalue=MIN_EIGENVALUE) -> Inertial:
    """pi (20,) moved to the nearest physical leg: each J's eigenvalues raised to >= min_eigenvalue max|lambda|.

    Nearest in the Frobenius norm of J, per link; a physical pi whose pseudo-
    inertias are no worse conditioned than 1 / min_eigenvalue comes back
    unchanged (to rounding). The default floor keeps the leg's slenderest
    direction (its links' r^2 / 4 against their mass, about 6e-4 for
    ``LegParams.default``) untouched and leaves every output physical in float32.
    """
    def link(pi_link):
        j = pseudo_inertia(pi_link)
        lam, vec = jnp.linalg.eigh(j)
        floor = min_eigenvalue * jnp.max(jnp.abs(lam))
        clamped = jnp.maximum(lam, floor)
        j_new = _linalg.einsum("ik,k,jk->ij", vec, clamped, vec)
        # An already physical link passes through exactly, not through eigh's rounding.
        return jnp.where(jnp.all(lam >= floor), pi_link, link_from_pseudo_inertia(0.5 * (j_new + j_new.T)))
    return jnp.concatenate([link(pi[BODY_PARAMS * i:BODY_PARAMS * (i + 1)]) for i in range(_bodies(pi))])


def _upper_entries(phi_link: jax.Array) -> dict:
    """{(i, k): U_ik} of U's nonzero entries from one link's (10,) log-Cholesky coordinates: exp'd diagonal."""
    return {(i, i): x for i, x in enumerate(jnp.exp(phi_link[:4]))} | dict(zip(_UPPER, phi_link[4:]))


def from_log_cholesky(phi: Inertial) -> Inertial:
    """The 20 inertial parameters of log-Cholesky coordinates phi (20,): physical for every finite phi.

    Per link, phi[0:4] are the logarithms of U's diagonal and phi[4:10] its
    upper off-diagonal entries (0,1), (0,2), (0,3), (1,2), (1,3), (2,3); J = U U^T.
    """
    def link(phi_link):  # U assembled entry by entry (no scatter, so it runs in the Pallas kernels too)
        entries = _upper_entries(phi_link)
        zero = jnp.zeros((), phi_link.dtype)
        u = jnp.stack([jnp.stack([entries.get((i, k), zero) for k in range(4)]) for i in range(4)])
        return link_from_pseudo_inertia(_linalg.matmul(u, u.T))
    return jnp.concatenate([link(phi[BODY_PARAMS * i:BODY_PARAMS * (i + 1)]) for i in range(_bodies(phi))])


def log_cholesky_regressor(y: jax.Array, phi: Inertial) -> jax.Array:
    """y (m, 20) times the Jacobian of ``from_log_cholesky`` at phi (20,): d(y theta)/d phi, (m, 20).

    Per link and row, y . theta = <G, J> = <G, U U^T> with G symmetric (4, 4)
    made of the row's 10 entries, so d(y . theta)/dU_ik = 2 (G U)_ik, times U_ii
    for a log-diagonal coordinate (U_ii = exp(phi_i)). Scalar arithmetic on U's
    entries and y's columns, about 30 products a row and link in place of a
    Jacobian by forward differentiation (20 tangents through ``from_log_cholesky``).
    """
    def link(y_link, phi_link):
        m, hx, hy, hz, ixx, ixy, iyy, ixz, iyz, izz = (y_link[:, j] for j in range(10))
        g2 = [[2 * (iyy + izz), -ixy, -ixz, hx], [-ixy, 2 * (ixx + izz), -iyz, hy],  # 2 G: the weights of
              [-ixz, -iyz, 2 * (ixx + iyy), hz], [hx, hy, hz, 2 * m]]  # J's entries in y . theta
        u = _upper_entries(phi_link)

        def g2_u(i, k):  # (2 G U)_ik; U_ak = 0 below its diagonal (a > k)
            return sum((g2[i][a] * u[a, k] for a in range(1, k + 1)), g2[i][0] * u[0, k])
        columns = [g2_u(i, i) * u[i, i] for i in range(4)] + [g2_u(i, k) for i, k in _UPPER]
        return jnp.stack(columns, axis=1)
    body = lambda i: slice(BODY_PARAMS * i, BODY_PARAMS * (i + 1))
    links = [link(y[:, body(i)], phi[body(i)]) for i in range(_bodies(phi))]
    return jnp.concatenate(links, axis=1)


def to_log_cholesky(pi: Inertial) -> Inertial:
    """The log-Cholesky coordinates (20,) of a physical pi (20,); the inverse of ``from_log_cholesky``.

    U = R L R with L L^T = R J R the Cholesky factor of J with rows and columns
    reversed (R), so that U is upper triangular with J = U U^T. NaN if pi is not physical.
    """
    def link(pi_link):
        j = pseudo_inertia(pi_link)
        u = jnp.linalg.cholesky(j[::-1, ::-1])[::-1, ::-1]
        return jnp.concatenate([jnp.log(jnp.diagonal(u)), jnp.stack([u[i, k] for i, k in _UPPER])])
    return jnp.concatenate([link(pi[BODY_PARAMS * i:BODY_PARAMS * (i + 1)]) for i in range(_bodies(pi))])


def params_from_inertial(p: LegParams, pi: Inertial) -> LegParams:
    """The leg with p's lengths and gravity and the inertial parameters pi (20,), unchecked (traceable); a
    ``RobotParams`` p: its robot with pi (10 nbody,).

    Per link: mass m, CoM c = h / m, inertia about the CoM I_o - m (c.c 1 - c c^T).
    """
    if isinstance(p, RobotParams):
        return RobotParams(p.robot, jnp.reshape(pi, p.pi.shape))
    masses, coms, inertias = [], [], []
    for i in range(LEG.bodies):
        mass, first, i_origin = _inertia.unpack_link(pi[BODY_PARAMS * i:BODY_PARAMS * (i + 1)])
        com = first / mass
        masses.append(mass)
        coms.append(com)
        inertias.append(i_origin - _inertia.parallel_axis(mass, com))
    return replace_unchecked(p, mass=jnp.stack(masses), com=jnp.stack(coms), inertia=jnp.stack(inertias))
