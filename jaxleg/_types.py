"""Shapes and dtypes of the public signatures (jaxtyping), for readers and type checkers.

They describe one leg; every function vmaps over leading batch axes. Nothing is
checked at run time (wrap a function in ``jaxtyping.jaxtyped`` with a checker for
that). Units are in each function's docstring.
"""

from __future__ import annotations

import jaxtyping
from jaxtyping import Array, Bool, Float

Joints = Float[Array, "4"]  # one value per joint: q (rad), qd (rad/s), qdd (rad/s^2) or tau (N m)
MassMatrix = Float[Array, "4 4"]  # kg m^2
Scalar = Float[Array, ""]
Flag = Bool[Array, ""]
Inertial = Float[Array, "20"]  # the 20 inertial parameters, INERTIAL_NAMES
LinkInertial = Float[Array, "10"]  # one link's: m, m c (3), the inertia about the joint (6)
InertialRegressor = Float[Array, "4 20"]
Theta = Float[Array, "n"]  # the parameters of a parametrisation ("com": 5, "inertial": 20, + friction columns)
Regressor = Float[Array, "4 n"]  # tau = Y theta
Projector = Float[Array, "n n"]  # onto the identifiable combinations of theta
TipJacobian = Float[Array, "3 4"]  # m/rad
ComParameters = Float[Array, "5"]  # the paper's theta' = (Lc1^2, Lc1, Lc2^2, Lc2, 1), scaled by a nominal leg
ComBasis = Float[Array, "20 5"]  # pi = basis theta for the "com" parametrisation
ComRegressor = Float[Array, "4 5"]
PseudoInertia = Float[Array, "4 4"]  # kg m^2, one link's
ComDistances = Float[Array, "2"]  # m, (Lc1, Lc2)
Key = jaxtyping.Key[Array, ""]  # a typed PRNG key, jax.random.key(seed)
Keys = jaxtyping.Key[Array, "legs"]  # one per leg of a batch
