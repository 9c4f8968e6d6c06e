"""Any robot from MJCF or URDF: its kinematic tree (``Robot``), rigid-body dynamics, inertial regressor and base
parameters, checked against MuJoCo C and Pinocchio. Fixed bases with hinge and slide joints; the paper's leg is
one instance (``Robot.from_mujoco`` of ``jaxleg.mjx.to_mjcf(p)``), equal to its hand-written dynamics."""

from jaxleg._robot import Frame as Frame
from jaxleg._robot import Robot as Robot
from jaxleg._robot import RobotParams as RobotParams
from jaxleg._base import BaseParameters as BaseParameters
from jaxleg._base import base_parameters as base_parameters
from jaxleg._tree import bias_torque as bias_torque
from jaxleg._robot_inputs import default_excitation as default_excitation
from jaxleg._tree import forward_dynamics as forward_dynamics
from jaxleg._tree import gravity_torque as gravity_torque
from jaxleg._tree import inertial_regressor as inertial_regressor
from jaxleg._tree import inverse_dynamics as inverse_dynamics
from jaxleg._tree import kinetic_energy as kinetic_energy
from jaxleg._tree import lagrangian_regressor as lagrangian_regressor
from jaxleg._tree import lagrangian_torque as lagrangian_torque
from jaxleg._tree import mass_matrix as mass_matrix
from jaxleg._tree import poses as poses
from jaxleg._tree import potential_energy as potential_energy
from jaxleg._tree import random_states as random_states
from jaxleg._robot_inputs import scaled_inertials as scaled_inertials
from jaxleg._robot_mjcf import robot_mjcf as robot_mjcf

__all__ = [
    "BaseParameters",
    "base_parameters",
    "bias_torque",
    "default_excitation",
    "forward_dynamics",
    "Frame",
    "gravity_torque",
    "inertial_regressor",
    "inverse_dynamics",
    "kinetic_energy",
    "lagrangian_regressor",
    "lagrangian_torque",
    "mass_matrix",
    "poses",
    "potential_energy",
    "random_states",
    "robot_mjcf",
    "RobotParams",
    "scaled_inertials",
]
