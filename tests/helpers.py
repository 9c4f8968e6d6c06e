"""Shared test fixtures: random physically valid legs and states; a user's environment for the CLI."""

import os
from pathlib import Path

import jax
import numpy as np

import jaxleg


def user_env(**extra) -> dict:
    """A bare environment for ``python -m jaxleg`` in a subprocess, as a user's shell runs it: the suite's
    compilation cache and its XLA flags (tests/conftest.py) kept, nothing else of the suite's; extra added."""
    kept = {key: os.environ[key] for key in ("JAXLEG_CACHE_DIR", "XLA_FLAGS") if key in os.environ}
    return {**kept, "PATH": "/usr/bin:/bin", **extra}


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def random_box_inertia(rng: np.random.Generator, mass: float, length: float) -> np.ndarray:
    """Inertia about the CoM of a solid box, rotated at random: always physical."""
    a, b, c = rng.uniform(0.03, 0.1), rng.uniform(0.03, 0.1), length
    diag = mass / 12.0 * np.array([b**2 + c**2, a**2 + c**2, a**2 + b**2])
    r = random_rotation(rng)
    return r @ np.diag(diag) @ r.T


def random_leg(seed: int) -> jaxleg.LegParams:
    """A random leg: lengths 0.3-0.5 m, masses 1-5 kg, CoM off-axis, full inertia."""
    rng = np.random.default_rng(seed)
    lengths = rng.uniform(0.3, 0.5, 2)
    mass = rng.uniform(1.0, 5.0, 2)
    com = np.stack([np.array([rng.uniform(-0.02, 0.02), rng.uniform(-0.02, 0.02),
                              rng.uniform(0.2, 0.8) * lengths[i]]) for i in range(2)])
    inertia = np.stack([random_box_inertia(rng, mass[i], lengths[i]) for i in range(2)])
    return jaxleg.LegParams(upper_length=lengths[0], lower_length=lengths[1], mass=mass, com=com,
                            inertia=inertia, gravity=np.array([0.0, 0.0, -9.81]))


def states(seed: int, n: int):
    q, qd, qdd = jaxleg.random_states(jax.random.key(seed), n)
    return np.asarray(q), np.asarray(qd), np.asarray(qdd)


def over_states(fn):
    """jit(vmap(fn)) over a batch of states for one leg: fn(p, *state_arrays)."""
    return jax.jit(jax.vmap(fn, in_axes=(None, 0, 0, 0)))


def documentation() -> str:
    """The README and every page of docs/, whitespace collapsed: where a stated claim must appear."""
    root = Path(__file__).parents[1]
    pages = [root / "README.md", *sorted((root / "docs").glob("*.md"))]
    return " ".join(" ".join(page.read_text().split()) for page in pages)
