"""What the reference lets the estimator see: the well-determined directions of its parameters.

Structural identifiability (``_truth``) asks which combinations of theta any motion
could reveal. This module asks which ones *this* motion reveals well. It stacks
the estimator's own regressor Y(q_ref, qd_ref, qdd_ref) over one period of the
reference (``excitation_period``) on the nominal leg, one row block a control
step. With friction columns it first removes from the rigid-body columns what
the friction columns can explain too, because those coefficients are estimated
alongside (the Schur complement of the information matrix). Its singular values
s_1 >= ... >= s_n are N m rms per unit of theta along each right singular vector:
how much torque a unit error in that direction makes over the period.

A direction is *well determined* when s_i >= cutoff s_1. The well-determined error
of an estimate is |W (theta_hat - theta)| / |W theta|, W the well-determined
directions' rows, and the Monte Carlo's ``converged`` uses it for every
parametrisation (docs/monte-carlo.md, "The statistics are over all legs").
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxleg import _base, _controllers, _inertia, _measurement, _regressors, _trajectories, _truth, _xla
from jaxleg._dims import INERTIAL_FIELDS
from jaxleg._types import Scalar, Theta

DEFAULT_CUTOFF = 0.01  # a direction is well determined when its singular value is >= 1 % of the largest


class WellDetermined(NamedTuple):
    """The spectrum of the estimator's regressor over one period of the reference (host arrays, float64)."""

    singular_values: np.ndarray  # (n,) descending, N m rms per unit of theta along each direction
    directions: np.ndarray  # (n, n) rows: the right singular vectors, in the estimator's coordinates theta[:n]
    cutoff: float  # a direction is well determined when its singular value is >= cutoff * the largest
    well_determined: np.ndarray  # (k,) int, the indices of the well-determined directions
    period_s: float  # s, the stretch of reference the regressor was stacked over

    def weights(self) -> np.ndarray:
        """(n,) 1.0 for a well-determined direction, 0.0 for the others."""
        return np.isin(np.arange(self.singular_values.shape[0]), self.well_determined).astype(np.float64)


def excitation_period(reference, duration: float) -> float:
    """s: one period of a ``MultiSine`` (1 / base_frequency), else the run's duration (no period to repeat)."""
    if isinstance(reference, _trajectories.MultiSine):
        return min(float(1.0 / np.asarray(reference.base_frequency)), duration)
    return duration


def spectrum_of(y_rigid: np.ndarray, y_extra: np.ndarray, cutoff: float, period_s: float) -> WellDetermined:
    """The ``WellDetermined`` of a stacked regressor: rigid-body columns (rows, n), co-estimated ones (rows, m).

    The rigid-body columns are projected off the span of the co-estimated ones first (their information's
    Schur complement); singular values are per root of the number of samples (rows / 4). Fewer rows than
    columns (a run shorter than the parameters need) leave the rest of the n directions at singular value 0.
    """
    if not 0.0 < cutoff < 1.0:
        raise ValueError(f"cutoff = {cutoff!r}; expected a fraction of the largest singular value in (0, 1)")
    y = np.asarray(y_rigid, np.float64)
    if y_extra.shape[1]:
        u, s, _ = np.linalg.svd(np.asarray(y_extra, np.float64), full_matrices=False)
        u = u[:, s > s[0] * 1e-10]
        y = y - u @ (u.T @ y)
    # vt (n, n) for any rows; U only as wide as it must be (rows x rows where rows < n)
    _, seen, vt = np.linalg.svd(y / np.sqrt(y.shape[0] / 4), full_matrices=y.shape[0] < y.shape[1])
    s = np.zeros(y.shape[1])
    s[:seen.shape[0]] = seen
    well = np.flatnonzero(s >= cutoff * s[0])
    return WellDetermined(s, vt, float(cutoff), well, float(period_s))


@functools.partial(_xla.jit, static_argnums=0)
def _sampled_regressors(steps: int, model, reference, velocity, control_dt):
    """The estimator's regressor (steps, nv, n) and its friction columns at the reference's first steps control
    instants (one program for every study cell and Monte Carlo of the same shapes)."""
    def regressors(t):
        ref = reference(t)
        return _controllers.regressor(model, ref.q, ref.qd, ref.qdd), _measurement.friction_columns(velocity, ref.qd)
    return jax.vmap(regressors)(jnp.arange(steps, dtype=control_dt.dtype) * control_dt)


def well_determined(loop, p_nom, reference, settings, cutoff: float = DEFAULT_CUTOFF) -> WellDetermined:
    """The well-determined directions of loop's estimator on the nominal leg p_nom over one period of reference.

    loop: a ``LoopConfig`` (its params, friction columns, control_dt and n_steps); settings: its
    ``LoopSettings`` (the friction columns' smoothing velocity). Samples the reference at every
    control step of one ``excitation_period``.
    """
    period = excitation_period(reference, loop.n_steps * loop.control_dt)
    steps = max(1, int(round(period / loop.control_dt)))
    model = _controllers.make_model(loop.params, p_nom)
    velocity = settings.effects.friction_velocity if loop.friction_columns else None
    y, extra = _sampled_regressors(steps, model, reference, velocity, jnp.asarray(loop.control_dt, p_nom.mass.dtype))
    rows = steps * y.shape[1]  # four joints' torques a control step
    return spectrum_of(np.asarray(y).reshape(rows, y.shape[-1]), np.asarray(extra).reshape(rows, extra.shape[-1]),
                       cutoff, steps * loop.control_dt)


def well_determined_error(rows: jax.Array, theta_hat: Theta, theta_true: Theta) -> Scalar:
    """|W (theta_hat - theta_true)| / |W theta_true|, W (n, n) the directions with weak ones zeroed; (...,)."""
    return _truth.relative_error(rows, theta_hat, theta_true)


def describe(params: str, p_nom, direction: np.ndarray, *, top: int = 3) -> str:
    """A direction of theta in physical terms: the inertial parameters it moves most, per unit along it, and how
    much of that change any torque could see at all.

    Parameters that enter no torque (the upper link's mass: link 1 turns about the fixed hip) are left
    out. The last clause is |P d pi| / |d pi|, P the projector on the identifiable inertial
    combinations: near 0, the direction is nearly one that no motion identifies (m2 against link 1's
    first moment and inertia, which the torques see only as m1 c1z + m2 L1 and I1 + m2 L1^2). A direction of
    base parameters is named in them (``BASE_NAMES``, a robot's ``BaseParameters.names``): each is seen.
    """
    robot = getattr(p_nom, "robot", None)
    if params == "base":
        names = _base.loop_base(robot, p_nom.pi.dtype).names(robot) if robot else _regressors.BASE_NAMES
        d = np.asarray(direction, np.float64) * np.sign(direction[np.argmax(np.abs(direction))])
        short = lambda name: f"base[{name.split(' ')[0]}]"  # the base parameter named after the one it keeps
        terms = [f"{short(names[i])} {d[i]:+.3g}" for i in np.argsort(-np.abs(d))[:top]
                 if abs(d[i]) >= 0.01 * abs(d).max()]
        return ", ".join(terms) + " (base parameters, each of which some torque identifies)"
    model = _controllers.make_model(params, p_nom)
    inertial = _truth.make_truth(_controllers.make_model("inertial", p_nom))
    moves = np.linalg.norm(np.asarray(inertial.stacked, np.float64), axis=0) > 0
    change = np.where(moves, np.asarray(model.basis, np.float64) @ direction, 0.0)
    change = change * np.sign(change[np.argmax(np.abs(change))])
    seen = np.linalg.norm(np.asarray(inertial.projector, np.float64) @ change) / np.linalg.norm(change)
    unit = lambda name: {"m": "kg", "mcx": "kg m", "mcy": "kg m", "mcz": "kg m"}.get(name.rsplit(".", 1)[1], "kg m^2")
    names = (tuple(f"{body}.{field}" for body in robot.body_names for field in INERTIAL_FIELDS) if robot
             else _inertia.INERTIAL_NAMES)
    terms = [f"{names[i]} {change[i]:+.3g} {unit(names[i])}" for i in np.argsort(-np.abs(change))[:top]]
    return ", ".join(terms) + f"; {seen:.2g} of it moves a combination any torque identifies"
