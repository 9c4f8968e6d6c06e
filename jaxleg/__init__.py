"""jaxleg: differentiable adaptive control of a 4-DoF robot leg, in JAX."""

from jaxleg._measurement import ACCELERATIONS as ACCELERATIONS
from jaxleg._measurement import FRICTION_COLUMNS as FRICTION_COLUMNS
from jaxleg._measurement import FilterState as FilterState
from jaxleg._step import Log as Log
from jaxleg._step import LoopState as LoopState
from jaxleg._loop_config import LoopConfig as LoopConfig
from jaxleg._loop_config import LoopSettings as LoopSettings
from jaxleg._loop_config import EstimatorSettings as EstimatorSettings
from jaxleg._loop_config import ScenarioSettings as ScenarioSettings
from jaxleg._loop_config import SensorSettings as SensorSettings
from jaxleg._loop_config import PLANTS as PLANTS
from jaxleg._inertia import attach_payload as attach_payload
from jaxleg._step import Setup as Setup
from jaxleg._step import make_setup as make_setup
from jaxleg._closed_loop import mjx_base_model as mjx_base_model
from jaxleg._truth import Truth as Truth
from jaxleg._truth import make_truth as make_truth
from jaxleg._truth import relative_error as relative_error
from jaxleg._closed_loop import initial_state as initial_state
from jaxleg._closed_loop import rollout as rollout
from jaxleg._closed_loop import rollout_segment as rollout_segment
from jaxleg._truth import true_theta as true_theta
from jaxleg._controllers import CONTROLLERS as CONTROLLERS
from jaxleg._controllers import Gains as Gains
from jaxleg._controllers import Model as Model
from jaxleg._controllers import PARAMETRISATIONS as PARAMETRISATIONS
from jaxleg._controllers import com_distances as com_distances
from jaxleg._controllers import first_moments as first_moments
from jaxleg._controllers import Controller as Controller
from jaxleg._controllers import ctc as ctc
from jaxleg._controllers import ctc_paper as ctc_paper
from jaxleg._controllers import make_controller as make_controller
from jaxleg._controllers import pd_gravity as pd_gravity
from jaxleg._controllers import slotine_li_control as slotine_li_control
from jaxleg._controllers import make_model as make_model
from jaxleg._controllers import nominal_theta as nominal_theta
from jaxleg._controllers import regressor as regressor
from jaxleg._dynamics import bias_torque as bias_torque
from jaxleg._dynamics import coriolis_matrix as coriolis_matrix
from jaxleg._dynamics import forward_dynamics as forward_dynamics
from jaxleg._dynamics import gravity_torque as gravity_torque
from jaxleg._dynamics import inverse_dynamics as inverse_dynamics
from jaxleg._dynamics import kinetic_energy as kinetic_energy
from jaxleg._dynamics import lagrangian as lagrangian
from jaxleg._dynamics import mass_matrix as mass_matrix
from jaxleg._dynamics import potential_energy as potential_energy
from jaxleg._errors import ConfigError as ConfigError
from jaxleg._estimators import DEFAULT_P0 as DEFAULT_P0
from jaxleg._estimators import ESTIMATORS as ESTIMATORS
from jaxleg._estimators import RLS_ESTIMATORS as RLS_ESTIMATORS
from jaxleg._estimators import PAIR_ESTIMATORS as PAIR_ESTIMATORS
from jaxleg._estimators import TRACKING_ESTIMATORS as TRACKING_ESTIMATORS
from jaxleg._estimators import Estimator as Estimator
from jaxleg._estimators import GainState as GainState
from jaxleg._estimators import Measurement as Measurement
from jaxleg._estimators import PhysicalRLSState as PhysicalRLSState
from jaxleg._estimators import RLSState as RLSState
from jaxleg._estimators import SqrtRLSState as SqrtRLSState
from jaxleg._estimators import make_estimator as make_estimator
from jaxleg._estimators import rls as rls
from jaxleg._estimators import rls_sqrt as rls_sqrt
from jaxleg._estimators import composite as composite
from jaxleg._estimators import gradient as gradient
from jaxleg._estimators import rls_physical as rls_physical
from jaxleg._estimators import slotine_li as slotine_li
from jaxleg._inertia import INERTIAL_NAMES as INERTIAL_NAMES
from jaxleg._inertia import inertial_parameters as inertial_parameters
from jaxleg._kinematics import Kinematics as Kinematics
from jaxleg._kinematics import forward_kinematics as forward_kinematics
from jaxleg._kinematics import tip_jacobian as tip_jacobian
from jaxleg._newton_euler import bias_torque_ne as bias_torque_ne
from jaxleg._newton_euler import forward_dynamics_ne as forward_dynamics_ne
from jaxleg._newton_euler import inertial_regressor_ne as inertial_regressor_ne
from jaxleg._newton_euler import inverse_dynamics_ne as inverse_dynamics_ne
from jaxleg._newton_euler import mass_matrix_ne as mass_matrix_ne
from jaxleg._params import LegParams as LegParams
from jaxleg._physical import from_log_cholesky as from_log_cholesky
from jaxleg._physical import is_physical as is_physical
from jaxleg._physical import params_from_inertial as params_from_inertial
from jaxleg._physical import project_physical as project_physical
from jaxleg._physical import pseudo_inertia as pseudo_inertia
from jaxleg._physical import to_log_cholesky as to_log_cholesky
from jaxleg._perturb import perturb as perturb
from jaxleg._plant import Plant as Plant
from jaxleg._plant import PlantEffects as PlantEffects
from jaxleg._plant import jax_plant as jax_plant
from jaxleg._plant import integrate_step as integrate_step
from jaxleg._plant import plant_step as plant_step
from jaxleg._regressors import BASE_COLUMNS as BASE_COLUMNS
from jaxleg._regressors import BASE_NAMES as BASE_NAMES
from jaxleg._regressors import COM_NAMES as COM_NAMES
from jaxleg._regressors import base_map as base_map
from jaxleg._regressors import Identifiability as Identifiability
from jaxleg._regressors import com_basis as com_basis
from jaxleg._regressors import com_parameters as com_parameters
from jaxleg._regressors import com_regressor as com_regressor
from jaxleg._regressors import friction_regressor as friction_regressor
from jaxleg._regressors import identifiability as identifiability
from jaxleg._regressors import inertial_regressor as inertial_regressor
from jaxleg._regressors import random_states as random_states
from jaxleg._trajectories import MultiSine as MultiSine
from jaxleg._xla import compiler_options as compiler_options
from jaxleg._trajectories import Quintic as Quintic
from jaxleg._trajectories import Reference as Reference
from jaxleg._trajectories import default_multisine as default_multisine
from jaxleg._trajectories import default_quintic as default_quintic
from jaxleg._trajectories import multisine as multisine
from jaxleg._trajectories import quintic as quintic
from jaxleg._reports import simulate_summary as simulate_summary
from jaxleg._reports import tune_summary as tune_summary
from jaxleg._reports import versions as versions

# the layers beside the core, each its own namespace (jaxleg.montecarlo.run_monte_carlo, ...)
from jaxleg import identification, kernels, mjx, montecarlo, robot, scenarios, study, tuning, types  # noqa: E402,F401
from jaxleg._robot import Robot as Robot  # noqa: E402

from jaxleg._version import __version__ as __version__

__all__ = [
    "ACCELERATIONS",
    "attach_payload",
    "BASE_COLUMNS",
    "base_map",
    "BASE_NAMES",
    "bias_torque",
    "bias_torque_ne",
    "com_basis",
    "com_distances",
    "COM_NAMES",
    "com_parameters",
    "com_regressor",
    "compiler_options",
    "composite",
    "ConfigError",
    "Controller",
    "CONTROLLERS",
    "coriolis_matrix",
    "ctc",
    "ctc_paper",
    "default_multisine",
    "DEFAULT_P0",
    "default_quintic",
    "Estimator",
    "ESTIMATORS",
    "EstimatorSettings",
    "FilterState",
    "first_moments",
    "forward_dynamics",
    "forward_dynamics_ne",
    "forward_kinematics",
    "FRICTION_COLUMNS",
    "friction_regressor",
    "from_log_cholesky",
    "Gains",
    "GainState",
    "gradient",
    "gravity_torque",
    "Identifiability",
    "identifiability",
    "INERTIAL_NAMES",
    "inertial_parameters",
    "inertial_regressor",
    "inertial_regressor_ne",
    "initial_state",
    "integrate_step",
    "inverse_dynamics",
    "inverse_dynamics_ne",
    "is_physical",
    "jax_plant",
    "Kinematics",
    "kinetic_energy",
    "lagrangian",
    "LegParams",
    "Log",
    "LoopConfig",
    "LoopSettings",
    "LoopState",
    "make_controller",
    "make_estimator",
    "make_model",
    "make_setup",
    "make_truth",
    "mass_matrix",
    "mass_matrix_ne",
    "Measurement",
    "mjx_base_model",
    "Model",
    "MultiSine",
    "multisine",
    "nominal_theta",
    "PAIR_ESTIMATORS",
    "PARAMETRISATIONS",
    "params_from_inertial",
    "pd_gravity",
    "perturb",
    "PhysicalRLSState",
    "Plant",
    "plant_step",
    "PlantEffects",
    "PLANTS",
    "potential_energy",
    "project_physical",
    "pseudo_inertia",
    "Quintic",
    "quintic",
    "random_states",
    "Reference",
    "regressor",
    "relative_error",
    "rls",
    "RLS_ESTIMATORS",
    "rls_physical",
    "rls_sqrt",
    "RLSState",
    "Robot",
    "rollout",
    "rollout_segment",
    "ScenarioSettings",
    "SensorSettings",
    "Setup",
    "simulate_summary",
    "slotine_li",
    "slotine_li_control",
    "SqrtRLSState",
    "tip_jacobian",
    "to_log_cholesky",
    "TRACKING_ESTIMATORS",
    "true_theta",
    "Truth",
    "tune_summary",
    "versions",
]
