"""The jaxtyping annotations of jaxleg's arrays, shapes of one leg (each function vmaps over leading axes)."""

from jaxleg._types import ComBasis as ComBasis
from jaxleg._types import ComDistances as ComDistances
from jaxleg._types import ComParameters as ComParameters
from jaxleg._types import ComRegressor as ComRegressor
from jaxleg._types import Flag as Flag
from jaxleg._types import Inertial as Inertial
from jaxleg._types import InertialRegressor as InertialRegressor
from jaxleg._types import Joints as Joints
from jaxleg._types import Key as Key
from jaxleg._types import Keys as Keys
from jaxleg._types import LinkInertial as LinkInertial
from jaxleg._types import MassMatrix as MassMatrix
from jaxleg._types import Projector as Projector
from jaxleg._types import PseudoInertia as PseudoInertia
from jaxleg._types import Regressor as Regressor
from jaxleg._types import Scalar as Scalar
from jaxleg._types import Theta as Theta
from jaxleg._types import TipJacobian as TipJacobian

__all__ = [
    "ComBasis",
    "ComDistances",
    "ComParameters",
    "ComRegressor",
    "Flag",
    "Inertial",
    "InertialRegressor",
    "Joints",
    "Key",
    "Keys",
    "LinkInertial",
    "MassMatrix",
    "Projector",
    "PseudoInertia",
    "Regressor",
    "Scalar",
    "Theta",
    "TipJacobian",
]
