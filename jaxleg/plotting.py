"""Matplotlib figures of legs and closed-loop logs (NumPy in, figures out)."""

from __future__ import annotations

import numpy as np

from jaxleg._kinematics import forward_kinematics
from jaxleg._mjcf import JOINT_NAMES


def _plt():
    import matplotlib.pyplot as plt  # imported lazily: the core never needs matplotlib
    return plt


def draw_leg(p, q, ax=None):
    """The leg in 3-D at joint angles q (4,) rad: hip, knee, tip and both centres of mass."""
    plt = _plt()
    if ax is None:
        ax = plt.figure(figsize=(5, 5)).add_subplot(projection="3d")
    kin = forward_kinematics(p, np.asarray(q))
    chain = np.stack([np.zeros(3), np.asarray(kin.knee), np.asarray(kin.tip)])
    ax.plot(*chain.T, "-o", lw=4, color="tab:blue", label="links")
    ax.scatter(*np.asarray(kin.com).T, color="tab:red", s=40, label="centres of mass")
    for rot, origin in zip(np.asarray(kin.rotations), chain[:2]):
        for axis, colour in zip(rot.T, ("r", "g", "b")):
            ax.quiver(*origin, *(0.1 * axis), color=colour, lw=1)
    reach = float(p.upper_length + p.lower_length)
    ax.set(xlim=(-reach, reach), ylim=(-reach, reach), zlim=(-reach, reach), xlabel="x (m)", ylabel="y (m)",
           zlabel="z (m)", title=f"q = {np.round(np.asarray(q), 2).tolist()} rad")
    ax.legend(loc="upper left")
    return ax


def plot_torque(log, ax=None):
    """The computed torque per joint over time (the paper's figure 3)."""
    plt = _plt()
    ax = ax or plt.figure(figsize=(8, 3)).gca()
    t, tau = np.asarray(log.t), np.asarray(log.tau)
    for j, name in enumerate(JOINT_NAMES):
        ax.step(t, tau[:, j], where="post", label=name)
    ax.set(xlabel="t (s)", ylabel="torque (N m)", title="Computed torque (zero-order hold)")
    ax.legend(ncol=4, fontsize="small")
    return ax


def plot_tracking(log, ax=None):
    """Joint trajectories against the reference (the paper's figure 4)."""
    plt = _plt()
    ax = ax or plt.figure(figsize=(8, 3)).gca()
    t, q, q_ref = np.asarray(log.t), np.asarray(log.q), np.asarray(log.q_ref)
    for j, name in enumerate(JOINT_NAMES):
        line, = ax.plot(t, q[:, j], label=name)
        ax.plot(t, q_ref[:, j], "--", color=line.get_color(), lw=1)
    ax.set(xlabel="t (s)", ylabel="q (rad)", title="Joint angles (solid) and reference (dashed)")
    ax.legend(ncol=4, fontsize="small")
    return ax


def plot_estimation_error(log, ax=None, names=None):
    """Squared parameter-estimation error over time, per parameter (the paper's figure 5)."""
    plt = _plt()
    ax = ax or plt.figure(figsize=(8, 3)).gca()
    t = np.asarray(log.t)
    err = (np.asarray(log.theta_hat) - np.asarray(log.theta_true)) ** 2
    names = names or [f"theta[{i}]" for i in range(err.shape[1])]
    if err.shape[1] <= 6:
        for i, name in enumerate(names):
            ax.semilogy(t, err[:, i] + 1e-30, label=name)
        ax.legend(ncol=3, fontsize="small")
    ax.semilogy(t, np.asarray(log.rel_error) ** 2, "k", lw=2, label="relative (identifiable)")
    ax.set(xlabel="t (s)", ylabel="squared error", title="Parameter estimation error")
    return ax


def summary_figure(log, names=None):
    """Torque, tracking and estimation error stacked in one figure."""
    plt = _plt()
    fig, axes = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    plot_torque(log, axes[0])
    plot_tracking(log, axes[1])
    plot_estimation_error(log, axes[2], names)
    fig.tight_layout()
    return fig


def tuning_figure(losses, information_losses=None, convergence: dict | None = None):
    """Loss history of a tuning run (and of the information-based design), and held-out CDFs.

    ``convergence`` maps a variant's name to its held-out legs' convergence times (s, inf for
    legs that did not converge).
    """
    plt = _plt()
    fig, axes = plt.subplots(1, 3 if convergence else 2, figsize=(15 if convergence else 10, 4))
    axes[0].plot(np.asarray(losses), "-o", ms=3)
    axes[0].set(xlabel="Adam step", ylabel="loss", title="Tuning through the closed loop")
    if information_losses is not None:
        axes[1].plot(np.asarray(information_losses), "-o", ms=3, color="tab:orange")
    axes[1].set(xlabel="Adam step", ylabel="-mean log eig(information)", title="Information-based design")
    if convergence:
        for name, conv in convergence.items():
            conv = np.sort(np.asarray(conv, float))
            axes[2].step(conv, np.arange(1, conv.size + 1) / max(1, conv.size), where="post", label=name)
        axes[2].set(xlabel="convergence time (s)", ylabel="fraction of held-out legs", ylim=(0, 1.02),
                    title="Held-out legs")
        axes[2].legend()
    fig.tight_layout()
    return fig
