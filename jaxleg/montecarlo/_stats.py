"""Per-leg statistics of a run: what a piece of control steps adds, joined over pieces, finished at the end.

A leg converges at the first control step from which its relative error stays below ``tol`` to the end, and only
if it stays below for at least the last ``hold`` steps; a leg that never does, or that diverged, never converged
(its convergence time is +inf).
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxleg import _controllers, _identifiable, _inertia, _linalg, _step
from jaxleg._params import LegParams
from jaxleg._reports import TRACKING_WINDOW_S
from jaxleg.montecarlo._config import ERROR_STRIDE, MonteCarloConfig


class LegStats(NamedTuple):
    """Per-leg statistics of one rollout (leading axis: legs).

    "Well determined": on the directions the reference excites well (``jaxleg.identification.well_determined``);
    "all directions": on every combination the torques identify at all (the structural projector).
    """

    rel_error: jax.Array  # (K / ERROR_STRIDE,) relative error on all identifiable directions, every 0.1 s
    well_determined_error: jax.Array  # (K / ERROR_STRIDE,) relative error on the well-determined directions
    final_error_per_param: jax.Array  # (n,) |theta_hat - theta| / |theta| per parameter at the end
    initial_rel_error: jax.Array  # () at t = 0 (the nominal leg's estimate), all directions
    initial_well_determined_error: jax.Array  # () at t = 0, well-determined directions
    final_rel_error: jax.Array  # () all directions
    final_well_determined_error: jax.Array  # ()
    period_mean_error: jax.Array  # () the well-determined error averaged over the run's last excitation period
    convergence_time: jax.Array  # () s, well determined; inf if not below tol over the last hold steps, or diverged
    convergence_time_all_directions: jax.Array  # () s, the same rule on all identifiable directions
    tracking_rms: jax.Array  # () rad over the last 2 s
    nonphysical_fraction: jax.Array  # () of the control steps whose estimate was not a physical leg
    theta_hat: jax.Array  # (n [+ FRICTION_COLUMNS],) the final estimate
    theta_true: jax.Array  # (n [+ FRICTION_COLUMNS],) the plant's parameters in the same parametrisation
    first_moment: jax.Array  # (2,) kg m, the final estimate's identifiable first moments (``first_moments``)
    true_first_moment: jax.Array  # (2,) kg m, the plant's
    com_distance: jax.Array  # (2,) m, the final estimate's first moments m_i c_i,z over the nominal masses
    true_com_distance: jax.Array  # (2,) m, the plant's
    mass_true: jax.Array  # (2,) kg, the plant's link masses
    com_floor: jax.Array  # (2,) m, |Lc_i (m_i / m_i,nom - 1)|: the CoM error of an exact first moment over m_i,nom
    diverged: jax.Array  # () bool


class Partial(NamedTuple):
    """Per-leg statistics of the steps run so far, what a time chunk adds to."""

    rel_error: jax.Array  # (k / ERROR_STRIDE,) the error history so far, all directions
    well_determined_error: jax.Array  # (k / ERROR_STRIDE,)
    initial_rel_error: jax.Array  # () the error at the run's first step
    initial_well_determined_error: jax.Array  # ()
    last_above: jax.Array  # () int32, the last step whose well-determined error was >= tol (-1: none yet)
    last_above_all: jax.Array  # () int32, the same for all directions
    tracking_sq: jax.Array  # () rad^2, sum of squared tracking errors inside the final window
    period_sum: jax.Array  # () sum of the well-determined error over the run's last excitation period
    final_error_per_param: jax.Array  # (n,) as of the last step run
    final_rel_error: jax.Array  # ()
    final_well_determined_error: jax.Array  # ()
    nonphysical_steps: jax.Array  # () int32, steps so far whose estimate was not a physical leg
    theta_hat: jax.Array  # (n [+ FRICTION_COLUMNS],) after the last step run
    theta_true: jax.Array  # (n [+ FRICTION_COLUMNS],)
    first_moment: jax.Array  # (2,) kg m
    true_first_moment: jax.Array  # (2,) kg m
    com_distance: jax.Array  # (2,) m
    true_com_distance: jax.Array  # (2,) m
    mass_true: jax.Array  # (2,) kg
    com_floor: jax.Array  # (2,) m
    diverged: jax.Array  # () bool


class Criteria(NamedTuple):
    """How a leg's estimate is judged, traced (a new tolerance or cutoff reuses the compiled programs)."""

    tol: jax.Array  # () relative error below which a leg counts as converged
    rows: jax.Array  # (n, n) the well-determined directions as rows, the others zero (``WellDetermined``)
    period_steps: jax.Array  # () int32, control steps of one excitation period (``period_mean_error``)


def criteria(config: "MonteCarloConfig", well: _identifiable.WellDetermined, dtype) -> Criteria:
    """The ``Criteria`` of config's tolerance and the well-determined directions ``well``, in dtype."""
    rows = well.weights()[:, None] * well.directions
    steps = max(1, int(round(well.period_s / config.loop.control_dt)))
    return Criteria(jnp.asarray(config.convergence.tol, dtype), jnp.asarray(rows, dtype), jnp.asarray(steps, jnp.int32))


def tracking_window(total_steps: int, control_dt: float) -> int:
    return min(total_steps, int(round(TRACKING_WINDOW_S / control_dt)))


class Readout(NamedTuple):
    """What a leg's statistics read off its plant and its estimates (``readout``)."""

    estimate: Callable  # theta_hat (n [+ extra],) -> (first moments (2,) kg m, CoM distances (2,) m)
    truth: Callable  # p_true (one leg) -> (first moments, CoM distances, masses (2,) kg, CoM floor (2,) m)


def readout(params: str, p_nom: LegParams) -> Readout:
    """The first moments and CoM distances of parametrisation params' estimates and of a plant, on nominal p_nom.

    The CoM distance of an estimate is its first moment m_i c_i,z over the nominal mass m_i,nom (for "com"
    exactly the paper's theta_b Lc1_nom and theta_d Lc2_nom): no torque tells a link's mass on its own.
    """
    model = _controllers.make_model(params, p_nom)
    n = model.basis.shape[1]
    if hasattr(p_nom, "robot"):  # a robot's bodies have no link axis: no first moments or CoM distances read off
        none = jnp.zeros(0, p_nom.pi.dtype)
        return Readout(lambda theta: (none, none), lambda p: (none, none, p.mass, none))

    def estimate(theta):
        pi = _linalg.matmul(model.basis, theta[:n])
        return _controllers.first_moments(p_nom, pi), _controllers.com_distances(params, p_nom, theta)

    def truth(p):
        lc = p.com[..., 2]
        return (_controllers.first_moments(p, _inertia.inertial_parameters(p)), lc, p.mass,
                jnp.abs(lc * (p.mass - p_nom.mass) / p_nom.mass))
    return Readout(estimate, truth)


class StepRecord(NamedTuple):
    """What a leg's statistics keep of each control step (``step_record``; leading axis K in a segment): scalars,
    not the estimate, so a run of many legs holds no (K, n) histories."""

    rel_error: jax.Array  # () all identifiable directions (``Log.rel_error``)
    well_determined_error: jax.Array  # () the well-determined directions
    tracking_sq: jax.Array  # () rad^2, |q - q_ref|^2
    physical: jax.Array  # () bool, ``Log.physical``


def step_record(rows: jax.Array, row: _step.Log) -> StepRecord:
    """One Log row's ``StepRecord``; rows (n, n) the well-determined directions (``Criteria.rows``)."""
    n = rows.shape[0]
    well = _identifiable.well_determined_error(rows, row.theta_hat[:n], row.theta_true[:n])
    return StepRecord(row.rel_error, well, jnp.sum((row.q - row.q_ref) ** 2), row.physical)


def log_records(rows: jax.Array, log: _step.Log) -> tuple[StepRecord, _step.Log]:
    """A whole Log's (K rows) records and its last row, what ``segment_stats`` reads."""
    return jax.vmap(lambda row: step_record(rows, row))(log), jax.tree.map(lambda x: x[-1], log)


def segment_stats(records: StepRecord, last: _step.Log, k0, total_steps: int, judge: Criteria, control_dt: float,
                  read: Readout, p_true: LegParams) -> Partial:
    """The statistics of one leg's steps k0, k0 + 1, ... of a run of total_steps: their records (K,) and the last
    step's Log row (its estimate, its diverged flag; p_true: its plant)."""
    k = k0 + jnp.arange(records.rel_error.shape[0])
    all_directions, well = records.rel_error, records.well_determined_error
    last_above = lambda error: jnp.max(jnp.where(~(error < judge.tol), k, -1)).astype(jnp.int32)
    in_window = k >= total_steps - tracking_window(total_steps, control_dt)
    in_period = k >= total_steps - jnp.minimum(judge.period_steps, total_steps)
    theta, theta_hat = last.theta_true, last.theta_hat
    per_param = jnp.abs(theta_hat - theta) / jnp.maximum(jnp.abs(theta), jnp.finfo(theta.dtype).tiny)
    first, com = read.estimate(theta_hat)
    true_first, true_com, mass, floor = read.truth(p_true)
    return Partial(all_directions[::ERROR_STRIDE], well[::ERROR_STRIDE], all_directions[0], well[0], last_above(well),
                   last_above(all_directions), jnp.sum(jnp.where(in_window, records.tracking_sq, 0.0)),
                   jnp.sum(jnp.where(in_period, well, 0.0)), per_param, all_directions[-1], well[-1],
                   jnp.sum(~records.physical).astype(jnp.int32), theta_hat, theta, first, true_first, com, true_com,
                   mass, floor, last.diverged)


def join(before: Partial | None, after: Partial) -> Partial:
    """The statistics of two consecutive pieces of a run (host arrays, legs leading)."""
    if before is None:
        return after
    history = lambda field: np.concatenate([getattr(before, field), getattr(after, field)], axis=-1)
    return after._replace(rel_error=history("rel_error"), well_determined_error=history("well_determined_error"),
                          initial_rel_error=before.initial_rel_error,
                          initial_well_determined_error=before.initial_well_determined_error,
                          last_above=np.maximum(before.last_above, after.last_above),
                          last_above_all=np.maximum(before.last_above_all, after.last_above_all),
                          tracking_sq=before.tracking_sq + after.tracking_sq,
                          period_sum=before.period_sum + after.period_sum,
                          nonphysical_steps=before.nonphysical_steps + after.nonphysical_steps)


def finish_stats(part: Partial, total_steps: int, control_dt: float, hold: int, period_steps: int) -> LegStats:
    """LegStats of a whole run from its accumulated statistics (numpy or jax arrays)."""
    xp = jnp if isinstance(part.final_rel_error, jax.Array) else np
    dtype = part.final_rel_error.dtype

    def convergence(last_above):
        start = last_above + 1  # the first step from which the error stays below tol
        ok = (total_steps - start >= max(hold, 1)) & ~part.diverged
        return xp.where(ok, start * control_dt, xp.inf).astype(dtype)
    rms = xp.sqrt(part.tracking_sq / (4 * tracking_window(total_steps, control_dt)))
    nonphysical = (part.nonphysical_steps / total_steps).astype(dtype)
    period_mean = (part.period_sum / min(period_steps, total_steps)).astype(dtype)
    return LegStats(part.rel_error, part.well_determined_error, part.final_error_per_param, part.initial_rel_error,
                    part.initial_well_determined_error, part.final_rel_error, part.final_well_determined_error,
                    period_mean, convergence(part.last_above), convergence(part.last_above_all), rms, nonphysical,
                    part.theta_hat, part.theta_true, part.first_moment, part.true_first_moment, part.com_distance,
                    part.true_com_distance, part.mass_true, part.com_floor, part.diverged)


def leg_stats(log: _step.Log, p_true: LegParams, p_nom: LegParams, config: MonteCarloConfig,
              well: _identifiable.WellDetermined) -> LegStats:
    """Statistics of one leg's whole Log (its plant p_true, the controller's p_nom), as the Monte Carlo takes them.

    ``well``: the run's well-determined directions (``jaxleg.identification.well_determined``).
    """
    total, loop = log.rel_error.shape[0], config.loop
    judge = criteria(config, well, log.theta_hat.dtype)
    part = segment_stats(*log_records(judge.rows, log), 0, total, judge, loop.control_dt,
                         readout(loop.params, p_nom), p_true)
    return finish_stats(part, total, loop.control_dt, config.convergence.hold, int(judge.period_steps))
