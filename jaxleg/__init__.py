"""jaxleg: differentiable adaptive control of a 4-DoF robot leg, in JAX."""

from jaxleg._dynamics import bias_torque as bias_torque
from jaxleg._dynamics import coriolis_matrix as coriolis_matrix
from jaxleg._dynamics import forward_dynamics as forward_dynamics
from jaxleg._dynamics import gravity_torque as gravity_torque
from jaxleg._dynamics import inverse_dynamics as inverse_dynamics
from jaxleg._dynamics import kinetic_energy as kinetic_energy
from jaxleg._dynamics import lagrangian as lagrangian
from jaxleg._dynamics import mass_matrix as mass_matrix
from jaxleg._dynamics import potential_energy as potential_energy
from jaxleg._inertia import INERTIAL_NAMES as INERTIAL_NAMES
from jaxleg._inertia import inertial_parameters as inertial_parameters
from jaxleg._kinematics import Kinematics as Kinematics
from jaxleg._kinematics import forward_kinematics as forward_kinematics
from jaxleg._kinematics import tip_jacobian as tip_jacobian
from jaxleg._mjcf import JOINT_NAMES as JOINT_NAMES
from jaxleg._mjcf import to_mjcf as to_mjcf
from jaxleg._newton_euler import bias_torque_ne as bias_torque_ne
from jaxleg._newton_euler import forward_dynamics_ne as forward_dynamics_ne
from jaxleg._newton_euler import inertial_regressor_ne as inertial_regressor_ne
from jaxleg._newton_euler import inverse_dynamics_ne as inverse_dynamics_ne
from jaxleg._newton_euler import mass_matrix_ne as mass_matrix_ne
from jaxleg._params import LegParams as LegParams
from jaxleg._plant import integrate_step as integrate_step
from jaxleg._plant import plant_step as plant_step
from jaxleg._regressors import COM_NAMES as COM_NAMES
from jaxleg._regressors import Identifiability as Identifiability
from jaxleg._regressors import com_basis as com_basis
from jaxleg._regressors import com_parameters as com_parameters
from jaxleg._regressors import com_regressor as com_regressor
from jaxleg._regressors import identifiability as identifiability
from jaxleg._regressors import inertial_regressor as inertial_regressor
from jaxleg._regressors import random_states as random_states


__version__ = "0.1.0"
