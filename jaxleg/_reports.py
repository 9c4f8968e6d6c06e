"""What a run reports, computed by the library so the commands and a notebook give the same numbers: one leg's
summary (``simulate_summary``), a tuning's (``tune_summary``), the versions the numbers depend on (``versions``).
A Monte Carlo's is ``jaxleg.montecarlo.summarise``."""

from __future__ import annotations

import numpy as np

from jaxleg import _controllers
from jaxleg._params import LegParams
from jaxleg._step import Log

TRACKING_WINDOW_S = 2.0  # s, the tracking RMS is over the run's last 2 s (the Monte Carlo's window too)


def versions(optional: tuple = ("mujoco", "mujoco-mjx")) -> dict:
    """{package: version} of jax, jaxlib, jaxleg and the optional packages (None: not installed), without
    importing them; jaxleg's is the running source's (also when it runs from a checkout, not installed)."""
    import importlib.metadata as md

    from jaxleg._version import __version__
    found = {"jax": md.version("jax"), "jaxlib": md.version("jaxlib"), "jaxleg": __version__}
    for name in optional:
        try:
            found[name] = md.version(name)
        except md.PackageNotFoundError:
            found[name] = None
    return found


def simulate_summary(log: Log, p_true: LegParams, p_nom: LegParams, params: str, control_dt: float) -> dict:
    """One run's numbers (host floats): the final relative error of the model's parameters (all of them, and on
    the identifiable combinations), the CoM distance errors (mm, upper and lower link), the tracking RMS over the
    last TRACKING_WINDOW_S (rad), whether it diverged, the share of steps whose estimate was not physical.

    log: ``rollout``'s (one leg); p_true its plant, p_nom the model's nominal leg; params the parametrisation.
    """
    log = Log(*map(np.asarray, log))
    n = _controllers.nominal_theta(params, p_nom).shape[0]  # the friction columns' coefficients follow
    last = min(len(log.t), int(round(TRACKING_WINDOW_S / control_dt)))
    theta_hat, theta_true = log.theta_hat[-1, :n], log.theta_true[-1, :n]
    robot = getattr(p_nom, "robot", None)  # a robot's bodies have no CoM distance along a link
    com = None if robot else np.asarray(_controllers.com_distances(params, p_nom, log.theta_hat[-1]))
    return {"final_rel_error": float(np.linalg.norm(theta_hat - theta_true) / np.linalg.norm(theta_true)),
            "final_rel_error_identifiable": float(log.rel_error[-1]),
            "com_distance_error_mm": None if robot else (1e3 * np.abs(com - np.asarray(p_true.com[:, 2]))).tolist(),
            **({"robot": robot.name, "joint_names": list(robot.joint_names)} if robot else {}),
            "tracking_rms": float(np.sqrt(np.mean((log.q - log.q_ref)[-last:] ** 2))),
            "diverged": bool(log.diverged[-1]),
            # base parameters fix no single leg's inertials: not judged
            "nonphysical_steps_fraction": None if params == "base" else float(np.mean(~log.physical))}


def _tuned(reference, settings) -> dict:
    as_list = lambda x: np.asarray(x).tolist()
    return {"sin_coef": as_list(reference.sin_coef), "cos_coef": as_list(reference.cos_coef),
            "kp": as_list(settings.gains.kp), "kd": as_list(settings.gains.kd),
            "forgetting": float(settings.estimator.forgetting), "p0": float(settings.estimator.p0)}


def tune_summary(result, information, settings, grad_error: float, heldout: dict) -> dict:
    """A tuning's numbers: the loss before and at its best iterate (the one returned) and its history, the
    gradient check, the tuned excitation and settings, the information-optimal excitation (``information``,
    tuned with the untuned ``settings``), and the held-out evaluation (``evaluate_heldout``'s summary)."""
    return {"loss_initial": float(result.losses[0]), "loss_final": float(np.min(result.losses)),
            "loss_history": np.asarray(result.losses).tolist(), "grad_check_rel_error": grad_error,
            "tuned": _tuned(result.reference, result.settings),
            "information": {"loss_initial": float(information.losses[0]),
                            "loss_final": float(np.min(information.losses)),
                            "reference": _tuned(information.reference, settings)},
            "heldout": heldout}
