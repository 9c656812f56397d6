"""deltacomp: error analysis, calibration and driving-angle compensation of rotary Delta robots.

The model and the numerical example are those of Shang et al., "Research on the Motion Error
Analysis and Compensation Strategy of the Delta Robot", Mathematics 2019, 7(5), 411. Lengths are in
mm and angles in rad throughout the library.
"""

from .exceptions import (
    ConvergenceError,
    DeltaCompError,
    InputFileError,
    ParameterError,
    RobotFileError,
    ShapeError,
    SingularPoseError,
    UnreachableError,
)
from .geometry import (
    BUILTIN_ROBOTS,
    ERROR_SOURCES,
    PER_CHAIN_SOURCES,
    ChainArrays,
    DeltaRobot,
    ErrorParams,
    load_robot,
)
from .backends import available_backends, backend
from . import families
from .families import RobotFamily, get_family
from .families.rotary import ROTARY, RotaryDelta
from .kinematics import (
    Amplification,
    Conditioning,
    ForwardResult,
    InverseResult,
    amplification,
    conditioning,
    dh_chain,
    solve_forward,
    solve_inverse,
)
from .error_models import MODELS, parameter_jacobian, parameter_names, position_error, transfer_coefficients
from .trajectory import paper_trajectory, paper_times
from .sensitivity import (
    ClearanceWorstCase,
    ModelGap,
    SourceRanking,
    clearance_worst_case,
    compare_models,
    rank_sources,
)
from .compensation import (
    PREDICTORS,
    CompensationResult,
    ErrorFit,
    FitBasis,
    compensate,
    compensate_with_fit,
    fit_errors,
    published_paper_fit,
)
from .tolerance import MonteCarloResult, SourceTolerance, Tolerances, load_tolerances, run_monte_carlo
from .workspace import GridSpec, accuracy_map, workspace_map
from .calibration import (
    CalibrationResult,
    Identifiability,
    MeasurementError,
    Measurements,
    PairPlan,
    PosePlan,
    calibrate,
    identifiability,
    plan_pairs,
    plan_poses,
    read_measurements,
)
from .errormap import ErrorMap, build_error_map, compare_with_model

__version__ = "0.1.0"

__all__ = [
    "BUILTIN_ROBOTS",
    "ERROR_SOURCES",
    "PER_CHAIN_SOURCES",
    "MODELS",
    "ChainArrays",
    "ClearanceWorstCase",
    "Amplification",
    "Conditioning",
    "ConvergenceError",
    "DeltaCompError",
    "DeltaRobot",
    "ErrorParams",
    "ForwardResult",
    "InputFileError",
    "InverseResult",
    "ModelGap",
    "ParameterError",
    "RobotFileError",
    "ShapeError",
    "SingularPoseError",
    "SourceRanking",
    "UnreachableError",
    "clearance_worst_case",
    "compare_models",
    "GridSpec",
    "MonteCarloResult",
    "SourceTolerance",
    "Tolerances",
    "accuracy_map",
    "load_tolerances",
    "run_monte_carlo",
    "workspace_map",
    "amplification",
    "available_backends",
    "backend",
    "conditioning",
    "dh_chain",
    "load_robot",
    "paper_times",
    "paper_trajectory",
    "parameter_jacobian",
    "parameter_names",
    "position_error",
    "rank_sources",
    "solve_forward",
    "solve_inverse",
    "transfer_coefficients",
    "PREDICTORS",
    "CompensationResult",
    "ErrorFit",
    "FitBasis",
    "compensate",
    "compensate_with_fit",
    "fit_errors",
    "published_paper_fit",
    # calibration (issue 5)
    "CalibrationResult",
    "ErrorMap",
    "Identifiability",
    "MeasurementError",
    "Measurements",
    "PairPlan",
    "PosePlan",
    "build_error_map",
    "calibrate",
    "compare_with_model",
    "identifiability",
    "plan_pairs",
    "plan_poses",
    "read_measurements",
]
