"""Matplotlib figures of legs and closed-loop logs (NumPy in, figures out)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxleg._io import write_atomic
from jaxleg._kinematics import forward_kinematics
from jaxleg._mjcf import JOINT_NAMES


def _plt():
    import matplotlib.pyplot as plt  # imported lazily: the core never needs matplotlib
    return plt


def save(fig, path, dpi: int = 100) -> None:
    """Write fig to path (its suffix names the format) atomically, then close it: a script's figures
    do not pile up in pyplot. Whatever backend is active (Agg where there is no display) draws it."""
    write_atomic(Path(path), lambda f: fig.savefig(f, format=Path(path).suffix.lstrip("."), dpi=dpi))
    _plt().close(fig)


def _chain(kin) -> np.ndarray:
    """Hip (the origin), knee and tip of ``Kinematics`` (batched or not), stacked on the second-last axis, m."""
    knee, tip = np.asarray(kin.knee), np.asarray(kin.tip)
    return np.stack([np.zeros_like(knee), knee, tip], axis=-2)


def _leg_axes(ax, p) -> None:
    """Equal axes that hold the whole reach of leg p, labelled in m."""
    reach = float(p.upper_length + p.lower_length)
    ax.set(xlim=(-reach, reach), ylim=(-reach, reach), zlim=(-reach, reach), xlabel="x (m)", ylabel="y (m)",
           zlabel="z (m)")


def draw_leg(p, q, ax=None):
    """The leg in 3-D at joint angles q (4,) rad: hip, knee, tip and both centres of mass."""
    plt = _plt()
    if ax is None:
        ax = plt.figure(figsize=(5, 5)).add_subplot(projection="3d")
    kin = forward_kinematics(p, np.asarray(q))
    chain = _chain(kin)
    ax.plot(*chain.T, "-o", lw=4, color="tab:blue", label="links")
    ax.scatter(*np.asarray(kin.com).T, color="tab:red", s=40, label="centres of mass")
    for rot, origin in zip(np.asarray(kin.rotations), chain[:2]):
        for axis, colour in zip(rot.T, ("r", "g", "b")):
            ax.quiver(*origin, *(0.1 * axis), color=colour, lw=1)
    _leg_axes(ax, p)
    ax.set_title(f"q = {np.round(np.asarray(q), 2).tolist()} rad")
    ax.legend(loc="upper left")
    return ax


def _joint_names(log, joint_names=None) -> tuple:
    """The joints' labels: joint_names if given, the leg's for a log of 4 joints, else q1, q2, ..."""
    width = np.asarray(log.q).shape[-1]
    if joint_names is not None:
        return tuple(joint_names)
    return JOINT_NAMES if width == len(JOINT_NAMES) else tuple(f"q{j + 1}" for j in range(width))


def plot_torque(log, ax=None, joint_names=None):
    """The computed torque per joint over time (the paper's figure 3); joint_names: a robot's (the leg's)."""
    plt = _plt()
    ax = ax or plt.figure(figsize=(8, 3)).gca()
    t, tau = np.asarray(log.t), np.asarray(log.tau)
    for j, name in enumerate(_joint_names(log, joint_names)):
        ax.step(t, tau[:, j], where="post", label=name)
    ax.set(xlabel="t (s)", ylabel="torque (N m)", title="Computed torque (zero-order hold)")
    ax.legend(ncol=4, fontsize="small")
    return ax


def plot_tracking(log, ax=None, joint_names=None):
    """Joint trajectories against the reference (the paper's figure 4); joint_names: a robot's (the leg's)."""
    plt = _plt()
    ax = ax or plt.figure(figsize=(8, 3)).gca()
    t, q, q_ref = np.asarray(log.t), np.asarray(log.q), np.asarray(log.q_ref)
    for j, name in enumerate(_joint_names(log, joint_names)):
        line, = ax.plot(t, q[:, j], label=name)
        ax.plot(t, q_ref[:, j], "--", color=line.get_color(), lw=1)
    ax.set(xlabel="t (s)", ylabel="q (rad or m)", title="Joint positions (solid) and reference (dashed)")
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


def summary_figure(log, names=None, joint_names=None):
    """Torque, tracking and estimation error stacked in one figure (names: the parameters', joint_names: the
    joints', default the leg's)."""
    plt = _plt()
    fig, axes = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    plot_torque(log, axes[0], joint_names)
    plot_tracking(log, axes[1], joint_names)
    plot_estimation_error(log, axes[2], names)
    fig.tight_layout()
    return fig


def tuning_figure(losses, information_losses=None, convergence: dict | None = None, duration: float | None = None):
    """Loss history of a tuning run (and of the information-based design), and held-out CDFs.

    ``convergence`` maps a variant's name to its held-out legs' convergence times (s, inf for
    legs that did not converge), drawn over all legs up to ``duration`` s.
    """
    plt = _plt()
    fig, axes = plt.subplots(1, 3 if convergence else 2, figsize=(15 if convergence else 10, 4))
    axes[0].plot(np.asarray(losses), "-o", ms=3)
    axes[0].set(xlabel="Adam step", ylabel="loss", title="Tuning through the closed loop")
    if information_losses is not None:
        axes[1].plot(np.asarray(information_losses), "-o", ms=3, color="tab:orange")
    axes[1].set(xlabel="Adam step", ylabel="-mean log eig(information)", title="Information-based design")
    if convergence:
        finite = [float(np.max(np.asarray(c, float)[np.isfinite(c)])) for c in convergence.values()
                  if np.any(np.isfinite(c))]
        plot_convergence_cdf(convergence, duration or (1.05 * max(finite) if finite else 1.0), axes[2])
        axes[2].set_title("Held-out legs (all of them)")
    fig.tight_layout()
    return fig


_STYLES = ("-", "--", "-.", ":")


def plot_convergence_cdf(curves: dict, duration: float, ax=None):
    """The fraction of all legs converged by time t, one curve per entry of ``curves``.

    ``curves`` maps a name to every leg's convergence time (s, inf for a leg that never
    converged or diverged): the denominator is all of them, so a curve ends at its converged
    fraction, held flat to ``duration``. Curves differ in line style as well as colour and are
    drawn thinner the later they come, so one that lies on another stays visible.
    """
    plt = _plt()
    ax = ax or plt.figure(figsize=(6, 4)).gca()
    for i, (name, conv) in enumerate(curves.items()):
        conv = np.asarray(conv, float)
        done = np.sort(conv[np.isfinite(conv)])
        t = np.concatenate([[0.0], done, [duration]])
        frac = np.concatenate([[0.0], np.arange(1, done.size + 1), [done.size]]) / max(1, conv.size)
        ax.step(t, frac, where="post", ls=_STYLES[i % len(_STYLES)], lw=max(1.0, 2.5 - 0.4 * i),
                label=f"{name} ({done.size / max(1, conv.size):.2f})")
    ax.set(xlabel="convergence time (s)", ylabel="fraction of all legs converged", ylim=(-0.02, 1.02),
           xlim=(0, duration), title="Convergence (never-converged legs count in the denominator)")
    ax.legend(fontsize="small")
    return ax


def monte_carlo_figure(stats, config):
    """A Monte Carlo's final errors, convergence CDF and error bands over time, all over every leg.

    ``stats``: the ``LegStats`` of all legs; ``config``: its ``MonteCarloConfig``. Diverged
    legs count as infinite error (outside the histogram, counted in its title).
    """
    plt = _plt()
    loop = config.loop
    duration = loop.n_steps * loop.control_dt
    bad = np.asarray(stats.diverged, bool)
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.2))
    final = np.where(bad, np.inf, np.asarray(stats.final_well_determined_error, float))
    shown = final[np.isfinite(final) & (final > 0)]
    if shown.size:
        axes[0].hist(np.log10(shown), bins=40)
    axes[0].axvline(np.log10(config.convergence.tol), color="k", ls="--", label=f"tol {config.convergence.tol:g}")
    axes[0].set(xlabel="log10 final relative error, well-determined directions", ylabel="legs",
                title=f"Final parameter error ({final.size - shown.size} of {final.size} legs off the axis)")
    axes[0].legend()
    hold = f"hold {config.convergence.hold * loop.control_dt:g} s"
    plot_convergence_cdf({f"well-determined directions, {hold}": stats.convergence_time,
                          f"all directions, {hold}": stats.convergence_time_all_directions}, duration, axes[1])
    history = np.where(bad[:, None], np.inf, np.asarray(stats.well_determined_error, float))
    t = np.arange(history.shape[1]) * loop.control_dt * 10
    with np.errstate(invalid="ignore"):
        bands = np.percentile(history, [5, 50, 95], axis=0)
    bands = np.where(np.isfinite(bands), bands, np.nan)
    axes[2].fill_between(t, bands[0], bands[2], alpha=0.3, label="p5-p95")
    axes[2].semilogy(t, bands[1], label="median")
    axes[2].axhline(config.convergence.tol, color="k", ls="--")
    axes[2].set(xlabel="t (s)", ylabel="relative error, well-determined directions", title="Error over time (all legs)")
    axes[2].legend()
    fig.suptitle(f"{final.size} legs, scenario {config.scenario}, {loop.controller} + {loop.estimator} "
                 f"({loop.params}, accel={loop.accel}), truth: {config.truth}")
    fig.tight_layout()
    return fig


def leg_points(p, q) -> np.ndarray:
    """The drawn chain for joint angles q (K, 4) rad: hip, knee and tip, (K, 3, 3) m."""
    import jax
    return _chain(jax.vmap(lambda qk: forward_kinematics(p, qk))(np.asarray(q)))


def animate(log, p, path, *, frames: int = 60, fps: int = 15, dpi: int = 72) -> Path:
    """Write an animation of the leg in 3-D over the run in ``log``: links and joints, the reference
    tip path (dashed) and the actual one so far, and in the title the time and the relative
    estimation error. ``p`` is the plant's leg (``LegParams``, one leg). ``path`` ending in ".gif"
    is written with Pillow, ".mp4" with ffmpeg (``matplotlib.animation.writers.is_available("ffmpeg")``
    says whether it is there). ``frames`` (at most len(log.t)) are spread evenly over the run and
    played at ``fps``. No display is needed. Returns the path written.
    """
    import tempfile

    from matplotlib import animation
    path = Path(path)
    writers = {".gif": "pillow", ".mp4": "ffmpeg"}
    if path.suffix not in writers:
        raise ValueError(f"path = {str(path)!r}; expected a name ending in .gif or .mp4")
    if not animation.writers.is_available(writers[path.suffix]):
        raise ValueError(f"path = {str(path)!r}: the {writers[path.suffix]} writer is not available here; "
                         "write a .gif (Pillow comes with matplotlib)")
    n = len(np.asarray(log.t))
    if isinstance(frames, bool) or not isinstance(frames, int) or not 1 <= frames:
        raise ValueError(f"frames = {frames!r}; expected a positive integer")
    steps = np.unique(np.linspace(0, n - 1, min(frames, n)).round().astype(int))
    actual, wanted = leg_points(p, log.q), leg_points(p, log.q_ref)
    t, error = np.asarray(log.t), np.asarray(log.rel_error)
    plt = _plt()
    fig = plt.figure(figsize=(5, 5))
    ax = fig.add_subplot(projection="3d")
    _leg_axes(ax, p)
    ax.plot(*wanted[:, 2].T, "--", lw=1, color="tab:gray", label="reference tip path")
    (trail,) = ax.plot([], [], [], lw=1.5, color="tab:orange", label="tip path")
    (links,) = ax.plot([], [], [], "-o", lw=4, color="tab:blue", label="links, joints")
    ax.legend(loc="upper left", fontsize=8)

    def draw(k):
        links.set_data_3d(*actual[k].T)
        trail.set_data_3d(*actual[:k + 1, 2].T)
        ax.set_title(f"t = {t[k]:5.2f} s   estimation error {error[k]:.2%}")
        return links, trail

    movie = animation.FuncAnimation(fig, draw, frames=steps, blit=False)
    try:
        with tempfile.TemporaryDirectory() as folder:  # the writers want a file name; the result lands whole
            movie.save(Path(folder) / path.name, writer=writers[path.suffix], fps=fps, dpi=dpi)
            write_atomic(path, lambda f: f.write((Path(folder) / path.name).read_bytes()))
    finally:
        plt.close(fig)
    return path
