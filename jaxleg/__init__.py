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
from jaxleg._kernel import rollout_legs as rollout_legs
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
from jaxleg._controllers import regressor as model_regressor
from jaxleg._dynamics import bias_torque as bias_torque
from jaxleg._dynamics import coriolis_matrix as coriolis_matrix
from jaxleg._dynamics import forward_dynamics as forward_dynamics
from jaxleg._dynamics import gravity_torque as gravity_torque
from jaxleg._dynamics import inverse_dynamics as inverse_dynamics
from jaxleg._dynamics import kinetic_energy as kinetic_energy
from jaxleg._dynamics import lagrangian as lagrangian
from jaxleg._dynamics import mass_matrix as mass_matrix
from jaxleg._dynamics import potential_energy as potential_energy
from jaxleg._defaults import auto_chunk as auto_chunk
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
from jaxleg._estimators import gradient as gradient_estimator
from jaxleg._estimators import rls_physical as rls_physical
from jaxleg._estimators import slotine_li as slotine_li
from jaxleg._identification import Fit as Fit
from jaxleg._identification import least_squares as offline_least_squares
from jaxleg._identification import stacked_regressor as stacked_regressor
from jaxleg._identification import TrajectoryFit as TrajectoryFit
from jaxleg._identification import trajectory_fit as trajectory_fit
from jaxleg._inertia import INERTIAL_NAMES as INERTIAL_NAMES
from jaxleg._inertia import inertial_parameters as inertial_parameters
from jaxleg._kernel import leg_map as leg_map
from jaxleg._kinematics import Kinematics as Kinematics
from jaxleg._kinematics import forward_kinematics as forward_kinematics
from jaxleg._kinematics import tip_jacobian as tip_jacobian
from jaxleg._mjcf import JOINT_NAMES as JOINT_NAMES
from jaxleg._mjcf import to_mjcf as to_mjcf
from jaxleg._mjx_plant import leg_model as mjx_leg_model
from jaxleg._mjx_plant import mjx_plant as mjx_plant
from jaxleg.montecarlo import LegStats as LegStats
from jaxleg.montecarlo import MonteCarloConfig as MonteCarloConfig
from jaxleg.montecarlo import Convergence as Convergence
from jaxleg.montecarlo import Execution as Execution
from jaxleg.montecarlo import Population as Population
from jaxleg.montecarlo import leg_stats as leg_stats
from jaxleg.montecarlo import read_well_determined as read_well_determined
from jaxleg._identifiable import WellDetermined as WellDetermined
from jaxleg._identifiable import well_determined as well_determined
from jaxleg._identifiable import well_determined_error as well_determined_error
from jaxleg.montecarlo import leg_table as leg_table
from jaxleg.montecarlo import quantile_interval as quantile_interval
from jaxleg.montecarlo import summary_of_table as summary_of_table
from jaxleg.montecarlo import wilson_interval as wilson_interval
from jaxleg.montecarlo import kernel_choice as kernel_choice
from jaxleg.montecarlo import run_monte_carlo as run_monte_carlo
from jaxleg.montecarlo import summarise as monte_carlo_summary
from jaxleg.montecarlo import identifiability_summary as monte_carlo_identifiability
from jaxleg._folder import FolderError as FolderError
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
from jaxleg._scenarios import PRESETS as PRESETS
from jaxleg._scenarios import Preset as Preset
from jaxleg._scenarios import SCENARIOS as SCENARIOS
from jaxleg._scenarios import Scenario as Scenario
from jaxleg._scenarios import preset as preset
from jaxleg._scenarios import scenario as scenario
from jaxleg._plant import integrate_step as integrate_step
from jaxleg._plant import plant_step as plant_step
from jaxleg._regressors import COM_NAMES as COM_NAMES
from jaxleg._regressors import Identifiability as Identifiability
from jaxleg._regressors import com_basis as com_basis
from jaxleg._regressors import com_parameters as com_parameters
from jaxleg._regressors import com_regressor as com_regressor
from jaxleg._regressors import friction_regressor as friction_regressor
from jaxleg._regressors import identifiability as identifiability
from jaxleg._regressors import inertial_regressor as inertial_regressor
from jaxleg._regressors import random_states as random_states
from jaxleg._study import SENSITIVITY as SENSITIVITY
from jaxleg._study import TABLE_HEADER as SENSITIVITY_TABLE_HEADER
from jaxleg._study import Cell as SensitivityCell
from jaxleg._study import StudySetup as StudySetup
from jaxleg._study import format_row as format_sensitivity_row
from jaxleg._study import reading as sensitivity_reading
from jaxleg._study import run_cell as run_sensitivity_cell
from jaxleg._study import run_cells as run_sensitivity_cells
from jaxleg._study import verdict_ranges as sensitivity_verdict_ranges
from jaxleg._study import tune_excitation as tune_excitation
from jaxleg._trajectories import MultiSine as MultiSine
from jaxleg._tuning import LOSSES as TUNING_LOSSES
from jaxleg._tuning import TuneConfig as TuneConfig
from jaxleg._tuning import TuneResult as TuneResult
from jaxleg._tuning import Tunable as Tunable
from jaxleg._tuning import apply as apply_tunable
from jaxleg._tuning import evaluate_heldout as evaluate_heldout
from jaxleg._tuning import grad_check as grad_check
from jaxleg._tuning import information_loss as information_loss
from jaxleg._tuning import loss as tuning_loss
from jaxleg._tuning import training_legs as tuning_legs
from jaxleg._tuning import tunable_from as tunable_from
from jaxleg._tuning import tune as tune
from jaxleg._xla import compiler_options as compiler_options
from jaxleg._trajectories import Quintic as Quintic
from jaxleg._trajectories import Reference as Reference
from jaxleg._trajectories import default_multisine as default_multisine
from jaxleg._trajectories import default_quintic as default_quintic
from jaxleg._trajectories import multisine as multisine
from jaxleg._trajectories import quintic as quintic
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

from jaxleg._version import __version__ as __version__

__all__ = [
    "ACCELERATIONS",
    "apply_tunable",
    "attach_payload",
    "auto_chunk",
    "bias_torque",
    "bias_torque_ne",
    "com_basis",
    "com_distances",
    "first_moments",
    "COM_NAMES",
    "com_parameters",
    "com_regressor",
    "ComBasis",
    "ComDistances",
    "ComParameters",
    "compiler_options",
    "composite",
    "ComRegressor",
    "ConfigError",
    "Controller",
    "CONTROLLERS",
    "Convergence",
    "coriolis_matrix",
    "ctc",
    "ctc_paper",
    "default_multisine",
    "DEFAULT_P0",
    "default_quintic",
    "Estimator",
    "ESTIMATORS",
    "EstimatorSettings",
    "evaluate_heldout",
    "Execution",
    "FilterState",
    "Fit",
    "Flag",
    "FolderError",
    "format_sensitivity_row",
    "forward_dynamics",
    "forward_dynamics_ne",
    "forward_kinematics",
    "FRICTION_COLUMNS",
    "friction_regressor",
    "from_log_cholesky",
    "Gains",
    "GainState",
    "grad_check",
    "gradient_estimator",
    "gravity_torque",
    "identifiability",
    "Identifiability",
    "Inertial",
    "INERTIAL_NAMES",
    "inertial_parameters",
    "inertial_regressor",
    "inertial_regressor_ne",
    "InertialRegressor",
    "information_loss",
    "initial_state",
    "integrate_step",
    "inverse_dynamics",
    "inverse_dynamics_ne",
    "is_physical",
    "jax_plant",
    "JOINT_NAMES",
    "Joints",
    "kernel_choice",
    "Key",
    "Keys",
    "Kinematics",
    "kinetic_energy",
    "lagrangian",
    "leg_map",
    "leg_stats",
    "read_well_determined",
    "WellDetermined",
    "well_determined",
    "well_determined_error",
    "leg_table",
    "LegParams",
    "LegStats",
    "LinkInertial",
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
    "MassMatrix",
    "Measurement",
    "mjx_base_model",
    "mjx_leg_model",
    "mjx_plant",
    "Model",
    "model_regressor",
    "monte_carlo_summary",
    "monte_carlo_identifiability",
    "MonteCarloConfig",
    "MultiSine",
    "multisine",
    "nominal_theta",
    "offline_least_squares",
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
    "Population",
    "potential_energy",
    "Preset",
    "preset",
    "PRESETS",
    "project_physical",
    "Projector",
    "pseudo_inertia",
    "PseudoInertia",
    "quantile_interval",
    "quintic",
    "Quintic",
    "random_states",
    "Reference",
    "Regressor",
    "relative_error",
    "rls",
    "RLS_ESTIMATORS",
    "rls_physical",
    "rls_sqrt",
    "RLSState",
    "rollout",
    "rollout_legs",
    "rollout_segment",
    "run_monte_carlo",
    "run_sensitivity_cell",
    "run_sensitivity_cells",
    "sensitivity_verdict_ranges",
    "Scalar",
    "scenario",
    "Scenario",
    "SCENARIOS",
    "ScenarioSettings",
    "SENSITIVITY",
    "SENSITIVITY_TABLE_HEADER",
    "SensitivityCell",
    "sensitivity_reading",
    "SensorSettings",
    "Setup",
    "slotine_li",
    "slotine_li_control",
    "SqrtRLSState",
    "stacked_regressor",
    "StudySetup",
    "summary_of_table",
    "Theta",
    "tip_jacobian",
    "TipJacobian",
    "to_log_cholesky",
    "to_mjcf",
    "TRACKING_ESTIMATORS",
    "trajectory_fit",
    "TrajectoryFit",
    "true_theta",
    "Truth",
    "Tunable",
    "tunable_from",
    "tune",
    "tune_excitation",
    "TuneConfig",
    "TuneResult",
    "tuning_legs",
    "tuning_loss",
    "TUNING_LOSSES",
    "wilson_interval",
]
