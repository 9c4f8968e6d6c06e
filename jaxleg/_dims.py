"""The robot's sizes, in one place: every count of joints, bodies, parameters and friction columns comes from here.

The paper's leg (``LEG``): four joints (z, y, x hip, y knee) and two moving bodies (the upper and lower link).
"""

from __future__ import annotations

from typing import NamedTuple

BODY_PARAMS = 10  # inertial parameters of one body: m, m c (3), the inertia about its frame's origin (6)
INERTIAL_FIELDS = ("m", "mcx", "mcy", "mcz", "Ixx", "Ixy", "Iyy", "Ixz", "Iyz", "Izz")  # their names, in order
FRICTION_KINDS = 3  # friction columns of one joint: viscous, Coulomb, offset


class Dims(NamedTuple):
    """A robot's sizes (static: folded into programs)."""

    joints: int  # nv, the length of q
    body_names: tuple  # the moving bodies that carry inertia, in the inertial parameters' order
    com_params: int  # the leg's CoM parametrisation theta' = (Lc1^2, Lc1, Lc2^2, Lc2, 1)
    base_params: int  # the combinations of the inertial parameters that joint torques identify

    @property
    def bodies(self) -> int:
        return len(self.body_names)

    @property
    def inertial(self) -> int:
        """The inertial parameters of all bodies, BODY_PARAMS each."""
        return BODY_PARAMS * self.bodies

    @property
    def friction_columns(self) -> int:
        """The friction columns of all joints: FRICTION_KINDS each."""
        return FRICTION_KINDS * self.joints

    def params(self, parametrisation: str) -> int:
        """The parameters of a parametrisation: "com", "inertial" or "base"."""
        counts = {"com": self.com_params, "inertial": self.inertial, "base": self.base_params}
        if parametrisation not in counts:
            raise ValueError(f"params = {parametrisation!r}; expected one of {tuple(counts)}")
        return counts[parametrisation]


LEG = Dims(joints=4, body_names=("upper", "lower"), com_params=5, base_params=16)
